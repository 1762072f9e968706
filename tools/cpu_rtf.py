"""CPU-time real-time factor of fig2_upper (geometric), min/median of N runs. usage: cpu.py N [dur]"""
import statistics, sys, time
from pcnmpc.config import load_scenario
from pcnmpc.loop.closed_loop import ClosedLoop
n = int(sys.argv[1]); dur = float(sys.argv[2]) if len(sys.argv) > 2 else 9.0
sc = load_scenario('examples/fig2_upper.yaml').with_changes(duration=dur, camera_mode='geometric')
cpu, wall = [], []
for _ in range(n):
    loop = ClosedLoop(sc)
    c0, w0 = time.process_time(), time.perf_counter()
    loop.run()
    cpu.append(time.process_time() - c0); wall.append(time.perf_counter() - w0)
print(f'cpu s: min {min(cpu):.3f} med {statistics.median(cpu):.3f}  -> cpu RTF max {dur/min(cpu):.2f} med {dur/statistics.median(cpu):.2f}')
print(f'wall s: min {min(wall):.3f} med {statistics.median(wall):.3f} -> wall RTF {dur/min(wall):.2f}')
