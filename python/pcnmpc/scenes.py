"""Random scenes (``pcnmpc.scenes``): see :mod:`pcnmpc.sim.scenes`."""

from .sim.scenes import *  # noqa: F403
from .sim.scenes import __all__  # noqa: F401
