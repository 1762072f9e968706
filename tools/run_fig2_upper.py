"""One fig2_upper run with the geometric camera for DURATION simulated seconds (for callgrind)."""

import sys

from pcnmpc.config import load_scenario
from pcnmpc.loop.closed_loop import ClosedLoop

sc = load_scenario("examples/fig2_upper.yaml").with_changes(
    duration=float(sys.argv[1]), camera_mode="geometric"
)
ClosedLoop(sc).run()
