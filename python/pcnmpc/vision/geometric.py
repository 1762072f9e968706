"""The geometric camera: the true corners projected with the platform's intrinsics plus Gaussian pixel
noise ``sigma_c``, then the shared pose path (the fast mode of tests and sweeps)."""

from __future__ import annotations

import time
from collections.abc import Iterable
from typing import Any

import numpy as np

from .. import _core
from ..rotations import quat_to_matrix
from ..sim.markers import MarkerSpec, check_markers
from .observation import CameraStats, MarkerObservation, Prediction
from .pose import PoseEstimator, PoseSettings, count_frame, side_px

__all__ = ["GeometricCamera"]


class GeometricCamera:
    """Projected true corners plus Gaussian pixel noise, then the shared pose path.

    A marker is seen when all corners are in front of the camera (depth > 1 cm) and the gates of
    :class:`PoseSettings` pass on the true corners: inside the image by ``border_px``, shortest
    side >= ``min_side_px`` and view angle <= ``max_view_angle_deg`` (75 deg by default). The noisy
    corners then go through the same gates and IPPE as a rendered image's.

    Args:
        params: the platform camera (its ``pixel_noise`` is sigma_c).
        markers: the scene's markers.
        size: side of the black square, m.
        rng: random generator of the pixel noise.
        settings: shared pose settings.
    """

    def __init__(
        self,
        params: Any,
        markers: Iterable[MarkerSpec],
        size: float,
        rng: np.random.Generator,
        settings: PoseSettings | None = None,
    ) -> None:
        self.estimator = PoseEstimator(params, size, settings)
        self.markers = check_markers(markers)
        self.rng = rng
        self.stats = CameraStats()
        self._noise = float(self.estimator.params.pixel_noise)
        self._P = np.array([m.p_WM for m in self.markers]).reshape(-1, 3)
        self._R = np.array([m.R_WM for m in self.markers]).reshape(-1, 3, 3)
        self._geom = _core.CameraModel(self.estimator.params, 0.01)
        self._R9 = np.ascontiguousarray(self._R.reshape(-1, 9))
        self._ids = [m.id for m in self.markers]
        s = self.estimator.settings
        self._gates = _core.VisibilityGates(s.border_px, s.min_side_px, self.estimator._cos_max)
        self._normals_ahead: np.ndarray | None = None  # see hand_back_normals

    def marker_poses_camera(
        self, p_WB: np.ndarray, q_WB: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """True marker poses in the camera frame: p_CM (n, 3) and R_CM (n, 3, 3)."""
        est = self.estimator
        R_WB = quat_to_matrix(np.asarray(q_WB, dtype=float))
        R_WC = R_WB @ np.asarray(est.params.R_BC)
        p_WC = np.asarray(p_WB, dtype=float) + R_WB @ np.asarray(est.params.p_BC)
        p_CM = (self._P - p_WC) @ R_WC
        R_CM = np.einsum("ji,njk->nik", R_WC, self._R)
        return p_CM, R_CM

    def _visible(self, p_WB: np.ndarray, q_WB: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Indices of the markers that pass the visibility gates and their noise-free corners
        (k, 8), in C++ (pcnmpc._core.visible_marker_corners: the same gates as PoseEstimator's)."""
        R_WB = quat_to_matrix(np.asarray(q_WB, dtype=float))
        return _core.visible_marker_corners(
            self._geom,
            self.estimator.size,
            self._gates,
            np.asarray(p_WB, dtype=float),
            R_WB,
            self._P,
            self._R9,
        )

    def project(self, p_WB: np.ndarray, q_WB: np.ndarray) -> dict[int, np.ndarray]:
        """Noise-free corners (4, 2) of the markers that pass the visibility gates, by id."""
        idx, corners = self._visible(p_WB, q_WB)
        return {self._ids[i]: c.reshape(4, 2) for i, c in zip(idx, corners, strict=True)}

    def observe(
        self,
        t: float,
        p_WB: np.ndarray | None = None,
        q_WB: np.ndarray | None = None,
        predicted: Prediction | None = None,
    ) -> list[MarkerObservation]:
        """Observations at time ``t`` of a body at the true pose ``(p_WB, q_WB [w, x, y, z])``."""
        if p_WB is None or q_WB is None:
            raise ValueError("GeometricCamera.observe needs the true body pose p_WB, q_WB")
        t0 = time.perf_counter()
        ids, noisy = self._noisy_corners(p_WB, q_WB)
        t1 = time.perf_counter()
        out = self.estimator.estimate_rows(t, ids, noisy, predicted, self.stats)
        self._timings(t0, t1, time.perf_counter())
        return out

    def fuse(
        self, t: float, p_WB: np.ndarray, q_WB: np.ndarray, filter: Any, fusion: Any
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`observe` and the filter's marker updates in one C++ call (``_core.FrameFusion``:
        the filter's predictions, the pose path, the updates with the mapped markers first, as
        ``Estimator.markers``), without observation objects. The same noise draws and stats.

        Args:
            filter: the ``_core.Eskf`` (``Estimator.core``).
            fusion: a ``_core.FrameFusion`` with room for the scene's markers.

        Returns:
            ids (n,), corners (n, 4, 2) and the reject codes (n,) (0: observed) of the tags that
            reached the pose path; ``fusion.estimates(n)`` has their results until its next run.
        """
        t0 = time.perf_counter()
        ids, noisy = self._noisy_corners(p_WB, q_WB)
        t1 = time.perf_counter()
        n = len(ids)
        ids_a = np.array(ids, dtype=np.int32)
        C = np.array(noisy, dtype=float).reshape(n, 4, 2)
        reject = np.zeros(n, dtype=np.int32)
        if n:
            est = self.estimator
            _, reject, amb, _ = fusion.run(
                t, filter, est._core, ids_a, C.reshape(n, 8), est.sigmas(C)
            )
            count_frame(self.stats, reject, amb)
        self._timings(t0, t1, time.perf_counter())
        return ids_a, C, reject

    def _noisy_corners(self, p_WB: np.ndarray, q_WB: np.ndarray) -> tuple[list[int], Any]:
        """Ids and noisy corners ((k, 4, 2) or k (4, 2)) of the tags that pass the gates."""
        self.stats.frames += 1
        table = self.estimator.noise_table
        idx, corners = self._visible(p_WB, q_WB)
        corners = corners.reshape(-1, 4, 2)
        if table is None:
            # One draw for the frame: the same stream as one (4, 2) draw per visible tag in turn.
            # s z with the stream's standard normals, the C++ loop's left over first: the bits
            # of normal(0, s), which NumPy draws as 0 + s z.
            z = self._standard_normals(8 * len(idx)).reshape(len(idx), 4, 2)
            noisy = corners + self._noise * z
            return [self._ids[i] for i in idx.tolist()], noisy
        # A calibrated camera: its noise and its misses at each tag's size.
        ids, rows = [], []
        for k, i in enumerate(idx):
            side = side_px(corners[k])
            if table.detection_rate is not None and self.rng.random() >= table.detection(side):
                self.stats.rejected["undetected"] += 1
                continue
            ids.append(self._ids[i])
            rows.append(corners[k] + self.rng.normal(0.0, table.sigma(side), size=(4, 2)))
        return ids, rows

    def _standard_normals(self, n: int) -> np.ndarray:
        """The next n standard normals of the pixel noise's stream: those drawn ahead first."""
        ahead = self._normals_ahead
        if ahead is None or not len(ahead):
            self._normals_ahead = None
            return self.rng.standard_normal(n)
        z, rest = ahead[:n], ahead[n:]
        self._normals_ahead = rest if len(rest) else None
        return z if len(z) == n else np.concatenate((z, self.rng.standard_normal(n - len(z))))

    def hand_back_normals(self, z: np.ndarray) -> None:
        """Standard normals of the pixel noise drawn ahead and not used (by ``_core.LoopRunner``):
        the next frames take them before drawing more, so the stream stays the generator's."""
        z = np.asarray(z, dtype=float).reshape(-1)
        if len(z):
            ahead = self._normals_ahead
            self._normals_ahead = z if ahead is None else np.concatenate((ahead, z))

    def take_normals_ahead(self) -> np.ndarray | None:
        """The normals handed back and not used yet (then none is held), or None."""
        z, self._normals_ahead = self._normals_ahead, None
        return z

    def _timings(self, t0: float, t1: float, t2: float) -> None:
        st = self.stats
        st.render_ms, st.detect_ms = 0.0, (t1 - t0) * 1e3
        st.pose_ms, st.total_ms = (t2 - t1) * 1e3, (t2 - t0) * 1e3
