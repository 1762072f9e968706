"""A camera sensor on top of MuJoCo's perfect image: motion blur, shot and read noise, gain, 8 bits.

The rendered frame is taken as the image at mid-exposure. Its grey levels are what the camera outputs
on average; ``gain`` sets how many photo-electrons make one grey level,
``e = DN * full_well / (255 * gain)``, so a higher gain (a darker scene) gives a noisier image of the
same brightness. Per pixel: shot noise (Poisson, as a Gaussian of variance ``e``), read noise
(``read_noise`` electrons rms), then rounding and clipping to 8 bits.

Motion blur: during the exposure ``exposure_ms`` the camera turns with its angular velocity
``omega_C`` (camera frame); the image at time ``s`` from mid-exposure is the mid image warped by the
rotation's homography ``H(s) = K Exp(omega_C s)^T K^-1``, and the frame is the mean of
``blur_samples`` such sub-frames over the exposure. The rotation dominates the blur of a multirotor's
onboard camera (at 2.6 rad/s and 4 ms, 3.3 px at f = 320 px, against 0.9 px for 1 m/s at 1.5 m): the
translation's flow is neglected. A blur below ``0.25`` px at the image border is skipped.

``ideal: true`` bypasses the whole model: the image is MuJoCo's, bit for bit.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from ..rotations import rotvec_to_matrix

__all__ = ["SensorModel", "blur_extent_px"]

_MIN_BLUR_PX = 0.25


@dataclass(frozen=True)
class SensorModel:
    """The onboard camera's sensor (platform file: ``camera.sensor``; every field optional).

    Defaults: a 60 Hz global-shutter grayscale machine-vision camera under indoor light (the
    paper's kind): 4 ms exposure, 10 000 e- full well, 4 e- read noise, gain 2.

    Attributes:
        ideal: True: no sensor effects (MuJoCo's image as it is).
        exposure_ms: exposure time, ms (motion blur); 0 = none.
        full_well: photo-electrons at full scale at gain 1.
        read_noise: read noise, electrons rms.
        gain: electrons per grey level are ``full_well / (255 gain)``; >= 1.
        blur_samples: sub-frames averaged over the exposure (>= 2 for blur; 1 = none).
    """

    ideal: bool = False
    exposure_ms: float = 4.0
    full_well: float = 10000.0
    read_noise: float = 4.0
    gain: float = 2.0
    blur_samples: int = 4

    def __post_init__(self) -> None:
        checks = (
            ("exposure_ms", 0.0 <= self.exposure_ms <= 100.0, "must be in [0, 100]"),
            ("full_well", self.full_well > 0.0, "must be positive"),
            ("read_noise", self.read_noise >= 0.0, "must be >= 0"),
            ("gain", self.gain >= 1.0, "must be >= 1"),
            ("blur_samples", 1 <= int(self.blur_samples) <= 32, "must be 1..32"),
        )
        for name, ok, problem in checks:
            v = getattr(self, name)
            if (
                isinstance(v, bool)
                or not (isinstance(v, (int, float)) and math.isfinite(v))
                or not ok
            ):
                raise ValueError(f"camera.sensor.{name}: {problem}, got {v!r}")

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any] | None) -> SensorModel:
        """From a platform file's ``camera.sensor`` mapping (None: the defaults)."""
        if data is None:
            return cls()
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"camera.sensor.{unknown[0]}: unknown field")
        return cls(**dict(data))

    def to_mapping(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @property
    def electrons_per_level(self) -> float:
        return self.full_well / (255.0 * self.gain)

    def apply(
        self,
        image: np.ndarray,
        K: np.ndarray,
        omega_C: np.ndarray,
        rng: np.random.Generator,
    ) -> np.ndarray:
        """The camera's output for the mid-exposure grayscale ``image`` (uint8 (H, W)), a camera
        of intrinsics ``K`` turning at ``omega_C`` (rad/s, OpenCV camera frame). New array."""
        if self.ideal:
            return np.array(image, dtype=np.uint8, copy=True)
        import cv2

        img = self.blur(np.asarray(image, dtype=np.uint8), K, omega_C)
        epl = np.float32(self.electrons_per_level)
        e = img * epl  # electrons
        sigma = np.sqrt(e + np.float32(self.read_noise**2))
        noise = np.empty_like(e)
        # OpenCV's generator (5x faster than NumPy's here), seeded from ours: reproducible per seed.
        cv2.setRNGSeed(int(rng.integers(2**31)))
        cv2.randn(noise, 0.0, 1.0)
        e += sigma * noise
        e *= np.float32(1.0) / epl
        e += np.float32(0.5)  # round half up on the way to 8 bits
        np.clip(e, 0.0, 255.0, out=e)
        return e.astype(np.uint8)

    def blur(self, img: np.ndarray, K: np.ndarray, omega_C: np.ndarray) -> np.ndarray:
        """Mean of the sub-frames over the exposure (float32 (H, W))."""
        n = int(self.blur_samples)
        tau = 1e-3 * self.exposure_ms
        h, w = img.shape
        if n < 2 or tau <= 0.0 or blur_extent_px(K, omega_C, tau, w, h) < _MIN_BLUR_PX:
            return img.astype(np.float32)
        import cv2

        K = np.asarray(K, dtype=float)
        Kinv = np.linalg.inv(K)
        acc = np.zeros((h, w), dtype=np.float32)
        for s in (np.arange(n) + 0.5) / n - 0.5:  # sub-frame times, centred on mid-exposure
            H = K @ rotvec_to_matrix(np.asarray(omega_C, float) * (s * tau)).T @ Kinv
            sub = cv2.warpPerspective(
                img, H, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
            )
            cv2.accumulate(sub, acc)
        acc *= np.float32(1.0 / n)
        return acc


def blur_extent_px(
    K: np.ndarray, omega_C: np.ndarray, tau: float, width: int, height: int
) -> float:
    """Largest displacement over the exposure ``tau`` among the image corners and centre, px."""
    K = np.asarray(K, dtype=float)
    H = K @ rotvec_to_matrix(np.asarray(omega_C, float) * tau).T @ np.linalg.inv(K)
    pts = np.array(
        [[0, 0], [width, 0], [0, height], [width, height], [width / 2, height / 2]], float
    )
    x = np.c_[pts, np.ones(len(pts))] @ H.T
    moved = x[:, :2] / x[:, 2:3]
    return float(np.max(np.linalg.norm(moved - pts, axis=1)))
