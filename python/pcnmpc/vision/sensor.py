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

import math
import threading
from collections.abc import Sequence

import numpy as np

from .. import _core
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
    out: np.ndarray | None = None,
) -> np.ndarray:
    """The camera's output for the mid-exposure grayscale ``image`` (uint8 (H, W)), a camera of
    intrinsics ``K`` turning at ``omega_C`` (rad/s, OpenCV camera frame). A new array, or
    ``out`` (uint8, the image's shape) written and returned."""
    if model.ideal:
        if out is None:
            return np.array(image, dtype=np.uint8, copy=True)
        out[...] = image
        return out
    import cv2

    img = blur(model, np.asarray(image, dtype=np.uint8), K, omega_C)
    # OpenCV's generator (5x faster than NumPy's here), seeded from ours: reproducible per seed.
    cv2.setRNGSeed(int(rng.integers(2**31)))
    return _noisy(model, img, out)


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
    Hs = (
        None
        if _skip_blur(model, K, omega_C, img.shape)
        else _sub_frame_homographies(model, K, omega_C)
    )
    epl, read_var = _noise_constants(model)
    for x0, y0, x1, y1 in rects:
        if Hs is None:
            planes = _scratch("planes", (1, y1 - y0, x1 - x0), np.uint8)
            planes[0] = img[y0:y1, x0:x1]
        else:
            planes = _warps(img, Hs, (x0, y0, x1, y1))
        noise = _scratch("noise", planes.shape[1:], np.float32)
        cv2.randn(noise, 0.0, 1.0)
        # The sub-frames' mean (cv2.accumulate, scaled), then _noisy's arithmetic, in one pass.
        _core.sensor_noise_planes(planes, noise, epl, read_var, out[y0:y1, x0:x1])


def _noise_constants(model: SensorModel) -> tuple[float, float]:
    """``(electrons per grey level, read noise variance)`` as the float32 values the noise's
    arithmetic uses (Python floats holding them exactly)."""
    return float(np.float32(model.electrons_per_level)), float(np.float32(model.read_noise**2))


def _noisy(model: SensorModel, img: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """Shot and read noise, rounding and clipping (float32 mean image -> uint8), drawn from
    OpenCV's generator as seeded; into ``out`` (uint8, the image's shape) when given.

    One C++ pass (``_core.sensor_noise``) of the float32 arithmetic of :func:`_noisy_numpy`, the
    same operations in the same order: the same pixels."""
    import cv2

    noise = _scratch("noise", img.shape, np.float32)
    cv2.randn(noise, 0.0, 1.0)
    if out is None:
        out = np.empty(img.shape, dtype=np.uint8)
    epl, read_var = _noise_constants(model)
    _core.sensor_noise(img, noise, epl, read_var, out)
    return out


def _noisy_numpy(model: SensorModel, img: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """:func:`_noisy` in NumPy (the reference of the tests). ``img`` is overwritten."""
    import cv2

    epl = np.float32(model.electrons_per_level)
    e = np.multiply(img, epl, out=img)  # electrons
    sigma = np.add(e, np.float32(model.read_noise**2))
    np.sqrt(sigma, out=sigma)
    noise = np.empty_like(e)
    cv2.randn(noise, 0.0, 1.0)
    sigma *= noise
    e += sigma
    e *= np.float32(1.0) / epl
    e += np.float32(0.5)  # round half up on the way to 8 bits
    np.clip(e, 0.0, 255.0, out=e)
    if out is None:
        return e.astype(np.uint8)
    out[...] = e  # the same truncation as astype
    return out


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
    boxes: bool = True,
) -> np.ndarray:
    """The mean of the sub-frames inside ``rect`` ``(x0, y0, x1, y1)``, float32.

    Each warp reads the whole image (a translation composed with the homography) and writes a
    box of the rectangle. Where the image is constant within the sub-frames' reach (half the blur
    extent and the bilinear neighbour: the floor around the tags) the mean is that constant, so
    only the boxes of the tiles where it is not are warped (the same values: a warp of a constant
    neighbourhood returns it exactly). ``boxes=False``: the whole rectangle (a region of interest
    around a tag, mostly not constant: the search would cost more than it saves)."""
    import cv2

    x0, y0, x1, y1 = rect
    h, w = img.shape
    out = img[y0:y1, x0:x1].astype(np.float32)
    tau = 1e-3 * model.exposure_ms
    K = np.asarray(K, dtype=float)
    w_C = np.asarray(omega_C, dtype=float)
    Hs = _sub_frame_homographies(model, K, w_C)
    if not boxes:
        _core.planes_mean(_warps(img, Hs, rect), out)
        return out
    reach = int(math.ceil(0.5 * blur_extent_px(K, w_C, tau, w, h))) + 2
    # Pixels of the rectangle whose (2 reach + 1)^2 neighbourhood is not constant.
    xa, ya, xb, yb = max(0, x0 - reach), max(0, y0 - reach), min(w, x1 + reach), min(h, y1 + reach)
    sub = img[ya:yb, xa:xb]
    kernel = np.ones((2 * reach + 1, 2 * reach + 1), np.uint8)
    varies = cv2.dilate(sub, kernel) != cv2.erode(sub, kernel)
    for bx0, by0, bx1, by1 in _boxes(varies[y0 - ya : y1 - ya, x0 - xa : x1 - xa]):
        box = (x0 + bx0, y0 + by0, x0 + bx1, y0 + by1)
        _core.planes_mean(_warps(img, Hs, box), out[by0:by1, bx0:bx1])
    return out


def _sub_frame_homographies(
    model: SensorModel, K: np.ndarray, omega_C: np.ndarray
) -> list[np.ndarray]:
    """``K Exp(omega_C s)^T K^-1`` at the sub-frames' times ``s``, centred on mid-exposure."""
    n = int(model.blur_samples)
    tau = 1e-3 * model.exposure_ms
    K = np.asarray(K, dtype=float)
    Kinv = _inverse(K)
    w_C = np.asarray(omega_C, dtype=float)
    return [K @ rotvec_to_matrix(w_C * (s * tau)).T @ Kinv for s in (np.arange(n) + 0.5) / n - 0.5]


def _inverse(K: np.ndarray) -> np.ndarray:
    """``np.linalg.inv(K)``, kept for the last ``K`` (the camera's, at every frame): the same
    values, computed once."""
    key = K.tobytes()
    if _inverse_cache and _inverse_cache[0] == key:
        return _inverse_cache[1]
    inv = np.linalg.inv(K)
    inv.setflags(write=False)
    _inverse_cache[:] = [key, inv]
    return inv


_inverse_cache: list = []


_TILE_PX = 16
_STEP_PX = 4


def _boxes(mask: np.ndarray) -> list[tuple[int, int, int, int]]:
    """Boxes ``(x0, y0, x1, y1)`` that cover every True pixel of ``mask``: the bounding boxes of the
    8-connected groups of ``_TILE_PX`` tiles that hold one, or the whole mask when they cover
    most of it.

    ``mask`` is a non-constant-neighbourhood mask of reach >= 2: each True pixel lies in a True
    square of 4 x 4 or more (the pixels whose neighbourhood holds the same two differing
    neighbours), cut to a rectangle that reaches the mask's edge where it is cut. The pixels of a
    4-px lattice and of the last row and column therefore find every group, and a box grown by
    3 px covers the pixels between them."""
    import cv2

    h, w = mask.shape
    ys = np.unique(np.r_[0:h:_STEP_PX, h - 1])
    xs = np.unique(np.r_[0:w:_STEP_PX, w - 1])
    rows, cols = np.nonzero(mask[np.ix_(ys, xs)])
    if not len(rows):
        return []
    t, g = _TILE_PX, _STEP_PX - 1
    tiles = np.zeros((-(-h // t), -(-w // t)), np.uint8)
    tiles[ys[rows] // t, xs[cols] // t] = 1
    if tiles.mean() > 0.6:
        return [(0, 0, w, h)]
    n, _, stats, _ = cv2.connectedComponentsWithStats(tiles, connectivity=8)
    return [
        (max(0, x * t - g), max(0, y * t - g), min(w, (x + bw) * t + g), min(h, (y + bh) * t + g))
        for x, y, bw, bh in (map(int, row[:4]) for row in stats[1:n])
    ]


def _warps(
    img: np.ndarray, Hs: Sequence[np.ndarray], rect: tuple[int, int, int, int]
) -> np.ndarray:
    """The sub-frames warped by the homographies ``Hs`` inside ``rect``: uint8 (n, h, w), a
    buffer the next call reuses (those of :func:`_warp_mean`, before their mean)."""
    import cv2

    x0, y0, x1, y1 = rect
    T = np.array([[1.0, 0.0, -x0], [0.0, 1.0, -y0], [0.0, 0.0, 1.0]])
    planes = _scratch("planes", (len(Hs), y1 - y0, x1 - x0), np.uint8)
    for k, H in enumerate(Hs):
        dst = planes[k]
        sub = cv2.warpPerspective(
            img,
            T @ H,
            (x1 - x0, y1 - y0),
            dst=dst,
            flags=cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_REPLICATE,
        )
        if sub is not dst:  # OpenCV wrote a new array (it did not here): copy it in
            dst[...] = sub
    return planes


_local = threading.local()


def _scratch(name: str, shape: tuple[int, ...], dtype: type) -> np.ndarray:
    """A C-contiguous array of ``shape`` at the head of a buffer of this thread's kept under
    ``name`` (grown as needed, reused by the next call: no new pages for each frame's
    temporaries)."""
    n = math.prod(shape)
    key = (name, np.dtype(dtype).str)
    buf = getattr(_local, "buffers", None)
    if buf is None:
        buf = _local.buffers = {}
    b = buf.get(key)
    if b is None or b.size < n:
        b = buf[key] = np.empty(max(n, 1), dtype=dtype)
    return b[:n].reshape(shape)


def _warp_mean(
    img: np.ndarray, Hs: Sequence[np.ndarray], rect: tuple[int, int, int, int]
) -> np.ndarray:
    """The mean of the sub-frames warped by the homographies ``Hs`` inside ``rect``, float32
    (NumPy and OpenCV: the reference of the tests)."""
    import cv2

    x0, y0, x1, y1 = rect
    T = np.array([[1.0, 0.0, -x0], [0.0, 1.0, -y0], [0.0, 0.0, 1.0]])
    acc = np.zeros((y1 - y0, x1 - x0), dtype=np.float32)
    for H in Hs:
        sub = cv2.warpPerspective(
            img, T @ H, (x1 - x0, y1 - y0), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
        )
        cv2.accumulate(sub, acc)
    acc *= np.float32(1.0 / len(Hs))
    return acc


def blur_extent_px(
    K: np.ndarray, omega_C: np.ndarray, tau: float, width: int, height: int
) -> float:
    """Largest displacement over the exposure ``tau`` among the image corners and centre, px.

    The last answer is kept: a frame asks it up to four times (regions, window, blur)."""
    K = np.asarray(K, dtype=float)
    w = np.asarray(omega_C, dtype=float)
    key = (w.tobytes(), float(tau), int(width), int(height), K.tobytes())
    if _extent_cache and _extent_cache[0] == key:
        return _extent_cache[1]
    H = K @ rotvec_to_matrix(w * tau).T @ _inverse(K)
    pts = np.array(
        [[0, 0, 1], [width, 0, 1], [0, height, 1], [width, height, 1], [width / 2, height / 2, 1]],
        float,
    )
    x = pts @ H.T
    moved = x[:, :2] / x[:, 2:3]
    out = float(np.sqrt(np.max(np.sum((moved - pts[:, :2]) ** 2, axis=1))))
    _extent_cache[:] = [key, out]
    return out


_extent_cache: list = []
