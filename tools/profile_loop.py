"""CPU-time profile of one fig2_upper run (geometric camera), split by component.
usage: prof.py OUT.prof [duration]"""
import cProfile, pstats, sys, time
from pcnmpc.config import load_scenario
from pcnmpc.loop.closed_loop import ClosedLoop
out = sys.argv[1]
dur = float(sys.argv[2]) if len(sys.argv) > 2 else 9.0
sc = load_scenario('examples/fig2_upper.yaml').with_changes(duration=dur, camera_mode='geometric')
loop = ClosedLoop(sc)
pr = cProfile.Profile(time.process_time)
c0 = time.process_time()
pr.enable(); loop.run(); pr.disable()
cpu = time.process_time() - c0
pr.dump_stats(out)
st = pstats.Stats(out).stats  # (file,line,name) -> (cc, nc, tt, ct, callers)
def cum(pred):
    return sum(v[3] for k, v in st.items() if pred(k))
def tot(pred):
    return sum(v[2] for k, v in st.items() if pred(k))
f = lambda path, name: (lambda k: k[0].endswith(path) and k[2] == name)
b = lambda name: (lambda k: k[0] == '~' and name in k[2])
total = cum(f('loop/closed_loop.py', '_advance'))
ctrl_cpp = tot(b('_core.prepare')) + tot(b('_core.feedback'))
ctrl = cum(f('control/controller.py', 'step')) + cum(f('control/controller.py', 'set_markers'))
cam = cum(f('vision/geometric.py', 'observe'))
ippe = tot(b('solvePnPGeneric'))
filt = (cum(f('loop/closed_loop.py', '_feed_imu')) + cum(f('estimation/eskf.py', 'markers'))
        + cum(f('loop/closed_loop.py', '_predicted_markers')))
filt_cpp = tot(b('process_imu')) + tot(b('update_marker'))
phys = cum(f('sim/world.py', 'step'))
mj = tot(b('mj_step'))
glue = total - ctrl - cam - filt - phys
print(f'run cpu (no profiler overhead excluded) {cpu:.3f} s, profiled _advance {total:.3f} s')
for name, v, inner in (('controller', ctrl, f'C++ prepare+feedback {ctrl_cpp:.3f}'),
                       ('filter (imu feed + marker update + prediction)', filt, f'C++ {filt_cpp:.3f}'),
                       ('camera/pose path', cam, f'solvePnPGeneric {ippe:.3f}'),
                       ('physics (World.step)', phys, f'mj_step {mj:.3f}'),
                       ('Python glue (log, estimate, crash check, ...)', glue, '')):
    print(f'{name:48s} {v:7.3f} s {100*v/total:5.1f} %   {inner}')
