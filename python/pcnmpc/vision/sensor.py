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

``ideal: true`` bypasses the whole model: the image is MuJoCo's, bit for bit. The parameters are
:class:`pcnmpc.config.SensorModel` (the platform file's ``camera.sensor``).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..config import SensorModel
from ..rotations import rotvec_to_matrix

__all__ = ["SensorModel", "apply_sensor", "apply_sensor_rects", "blur", "blur_extent_px"]

_MIN_BLUR_PX = 0.25


def apply_sensor(
    model: SensorModel,
    image: np.ndarray,
    K: np.ndarray,
    omega_C: np.ndarray,
    rng: np.random.Generator,
) -> np.ndarray:
    """The camera's output for the mid-exposure grayscale ``image`` (uint8 (H, W)), a camera of
    intrinsics ``K`` turning at ``omega_C`` (rad/s, OpenCV camera frame). A new array."""
    if model.ideal:
        return np.array(image, dtype=np.uint8, copy=True)
    import cv2

    img = blur(model, np.asarray(image, dtype=np.uint8), K, omega_C)
    # OpenCV's generator (5x faster than NumPy's here), seeded from ours: reproducible per seed.
    cv2.setRNGSeed(int(rng.integers(2**31)))
    return _noisy(model, img)


def apply_sensor_rects(
    model: SensorModel,
    image: np.ndarray,
    K: np.ndarray,
    omega_C: np.ndarray,
    rng: np.random.Generator,
    rects: Sequence[tuple[int, int, int, int]],
    out: np.ndarray,
) -> None:
    """:func:`apply_sensor` inside the rectangles ``(x0, y0, x1, y1)`` only, written into ``out``
    (uint8, the image's shape; the rest of ``out`` is left as it is). Each rectangle's blur is the
    full image's blur there (its sub-frames are warped from the whole mid-exposure image); its
    noise is drawn for its own pixels (one seed from ``rng`` for the call, the rectangles in turn)."""
    img = np.asarray(image, dtype=np.uint8)
    if model.ideal:
        for x0, y0, x1, y1 in rects:
            out[y0:y1, x0:x1] = img[y0:y1, x0:x1]
        return
    import cv2

    cv2.setRNGSeed(int(rng.integers(2**31)))
    skip = _skip_blur(model, K, omega_C, img.shape)
    for rect in rects:
        x0, y0, x1, y1 = rect
        sub = (
            img[y0:y1, x0:x1].astype(np.float32)
            if skip
            else _blur_warps(model, img, K, omega_C, rect)
        )
        out[y0:y1, x0:x1] = _noisy(model, sub)


def _noisy(model: SensorModel, img: np.ndarray) -> np.ndarray:
    """Shot and read noise, rounding and clipping (float32 mean image -> uint8), drawn from
    OpenCV's generator as seeded."""
    import cv2

    epl = np.float32(model.electrons_per_level)
    e = img * epl  # electrons
    sigma = np.sqrt(e + np.float32(model.read_noise**2))
    noise = np.empty_like(e)
    cv2.randn(noise, 0.0, 1.0)
    e += sigma * noise
    e *= np.float32(1.0) / epl
    e += np.float32(0.5)  # round half up on the way to 8 bits
    np.clip(e, 0.0, 255.0, out=e)
    return e.astype(np.uint8)


def blur(model: SensorModel, img: np.ndarray, K: np.ndarray, omega_C: np.ndarray) -> np.ndarray:
    """Mean of the sub-frames over the exposure (float32 (H, W)); the image itself (as float32)
    when the blur would stay below a quarter of a pixel."""
    if _skip_blur(model, K, omega_C, img.shape):
        return img.astype(np.float32)
    h, w = img.shape
    return _blur_warps(model, img, K, omega_C, (0, 0, w, h))


def _skip_blur(model: SensorModel, K: np.ndarray, omega_C: np.ndarray, shape: tuple) -> bool:
    tau = 1e-3 * model.exposure_ms
    h, w = shape[:2]
    return (
        int(model.blur_samples) < 2
        or tau <= 0.0
        or blur_extent_px(K, omega_C, tau, w, h) < _MIN_BLUR_PX
    )


def _blur_warps(
    model: SensorModel,
    img: np.ndarray,
    K: np.ndarray,
    omega_C: np.ndarray,
    rect: tuple[int, int, int, int],
) -> np.ndarray:
    """The mean of the sub-frames inside ``rect`` ``(x0, y0, x1, y1)``, float32: each warp reads
    the whole image (a translation composed with the homography), writes the rectangle only."""
    import cv2

    n = int(model.blur_samples)
    tau = 1e-3 * model.exposure_ms
    x0, y0, x1, y1 = rect
    K = np.asarray(K, dtype=float)
    Kinv = np.linalg.inv(K)
    T = np.array([[1.0, 0.0, -x0], [0.0, 1.0, -y0], [0.0, 0.0, 1.0]])
    acc = np.zeros((y1 - y0, x1 - x0), dtype=np.float32)
    for s in (np.arange(n) + 0.5) / n - 0.5:  # sub-frame times, centred on mid-exposure
        H = T @ K @ rotvec_to_matrix(np.asarray(omega_C, float) * (s * tau)).T @ Kinv
        sub = cv2.warpPerspective(
            img, H, (x1 - x0, y1 - y0), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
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
