"""Control: the perception-aware RTI N-MPC of the paper's Sec. IV (:class:`Controller`), its
references, and the OCP-QP solver beneath it (:mod:`pcnmpc.control.qp`)."""

from __future__ import annotations

from .controller import Controller, ControllerStats, ControllerWeights
from .reference import ReferenceSample, WaypointTrajectory

__all__ = [
    "Controller",
    "ControllerStats",
    "ControllerWeights",
    "ReferenceSample",
    "WaypointTrajectory",
]
