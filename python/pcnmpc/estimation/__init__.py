"""State estimation: the ESKF-SLAM of the paper's Sec. III (C++ core) behind :class:`Estimator`."""

from __future__ import annotations

from .eskf import EskfSettings, EskfStats, EskfStatus, Estimator, make_settings

__all__ = ["EskfSettings", "EskfStats", "EskfStatus", "Estimator", "make_settings"]
