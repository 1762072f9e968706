"""What the tuning page draws: the 3D scene (viser) and the onboard camera image.

World frame: z up (MuJoCo's). The scene: the ground, the markers as their tag images, the vehicle's
body frame with its arms and rotors and the camera frustum, the reference path, the flown trail, the
controller's predicted horizon (nodes coloured by the plan's visible count against n_min), and the
estimated markers as their 3-sigma position ellipsoids.
"""

from __future__ import annotations

import math
from typing import Any

import cv2
import numpy as np

from ..rotations import matrix_to_quat, quat_multiply, quat_to_matrix
from ..sim.tags import full_side, tag_image

__all__ = ["SceneView", "camera_image"]

# Marker image frame in viser: image x right, y down, seen from -z (OpenCV). A printed tag has x
# right, y up, z towards the viewer: the image frame is the marker frame turned by pi about x.
_Q_X_PI = np.array([0.0, 1.0, 0.0, 0.0])
_TRAIL_MAX = 4000
_GREEN, _ORANGE, _BLUE = (40, 170, 60), (235, 120, 20), (30, 110, 230)


def _segments(points: np.ndarray) -> np.ndarray:
    p = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    if len(p) < 2:
        p = np.vstack([p, p]) if len(p) else np.zeros((2, 3), np.float32)
    return np.stack([p[:-1], p[1:]], axis=1)


def _circle(center: np.ndarray, normal: np.ndarray, radius: float, n: int = 20) -> np.ndarray:
    normal = normal / np.linalg.norm(normal)
    a = np.cross(normal, [1.0, 0.0, 0.0])
    if np.linalg.norm(a) < 1e-6:
        a = np.cross(normal, [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(normal, a)
    th = np.linspace(0.0, 2.0 * math.pi, n + 1)
    return center + radius * (np.cos(th)[:, None] * a + np.sin(th)[:, None] * b)


class SceneView:
    """The 3D scene of one closed loop; :meth:`update` moves what moves."""

    def __init__(self, server: Any, loop: Any) -> None:
        self.server = server
        sc = loop.scenario
        scene = server.scene
        scene.set_up_direction("+z")
        # Shadows cost the most in a software-rendered browser (SwiftShader over SSH) and add
        # nothing to a tuning view.
        scene.configure_default_lights(enabled=True, cast_shadow=False)
        # No environment map: the page would wait for its HDR image (the canvas stays faded until
        # it is decoded, seconds in software WebGL) and it only adds reflections.
        scene.configure_environment_map(hdri=None)
        markers = sc.markers
        pts = [np.asarray(m.position, float) for m in markers.items]
        t_ref = np.linspace(0.0, sc.duration, max(50, int(sc.duration * 20)))
        p_ref = np.asarray(loop.reference(t_ref)[0])
        pts += list(p_ref)
        allp = np.array(pts).reshape(-1, 3)
        lo, hi = allp.min(axis=0) - 1.5, allp.max(axis=0) + 1.5
        center = 0.5 * (lo + hi)
        side = float(max(hi[0] - lo[0], hi[1] - lo[1], 4.0))
        self.ground = scene.add_grid(
            "/ground",
            width=side,
            height=side,
            plane="xy",
            cell_size=0.25,
            section_size=1.0,
            plane_color=(225, 228, 232),
            plane_opacity=1.0,
            position=(center[0], center[1], -0.002),
        )
        full = full_side(markers.size)
        for m in markers.items:
            img = np.repeat(tag_image(m.id, pixels_per_cell=8)[:, :, None], 3, axis=2)
            q = quat_multiply(matrix_to_quat(m.rotation), _Q_X_PI)
            scene.add_image(
                f"/markers/tag{m.id}",
                img,
                render_width=full,
                render_height=full,
                format="png",
                wxyz=q,
                position=np.asarray(m.position) + 0.002 * m.normal,
                cast_shadow=False,
            )
            scene.add_label(
                f"/markers/tag{m.id}_id",
                f"{m.id}",
                position=np.asarray(m.position) + (0.6 * full + 0.02) * m.rotation[:, 1],
            )
        scene.add_line_segments("/reference", _segments(p_ref), (120, 120, 130), thickness=0.012)
        wps = np.array([w.position for w in sc.waypoints]).reshape(-1, 3)
        scene.add_point_cloud(
            "/reference_waypoints",
            wps,
            (120, 120, 130),
            point_size=0.06,
            point_shape="circle",
            precision="float32",
        )
        self.target = scene.add_icosphere("/reference_now", 0.03, (120, 120, 130))
        # The vehicle: its body frame, arms, rotor discs and the camera frustum.
        plat = sc.platform
        self.vehicle = scene.add_frame("/vehicle", axes_length=0.25, axes_radius=0.008)
        props = np.array([p.position for p in plat.propellers])
        arms = np.stack([np.zeros_like(props), props], axis=1)
        scene.add_line_segments("/vehicle/arms", arms, (50, 50, 55), thickness=0.015)
        reach = float(np.max(np.linalg.norm(props, axis=1)))
        rotor_r = 0.45 * reach * math.sin(math.pi / max(len(props), 3)) + 0.03
        for i, p in enumerate(plat.propellers):
            ring = _circle(np.asarray(p.position), np.asarray(p.direction), rotor_r)
            color = _BLUE if p.spin > 0 else _ORANGE
            scene.add_line_segments(f"/vehicle/rotor{i}", _segments(ring), color, thickness=0.008)
        cam = plat.camera
        scene.add_camera_frustum(
            "/vehicle/camera",
            fov=2.0 * math.atan(cam.tan_half_v),
            aspect=cam.width / cam.height,
            scale=0.18,
            thickness=0.006,
            color=(20, 90, 200),
            position=np.asarray(cam.position),
            wxyz=matrix_to_quat(np.asarray(cam.R_BC)),
        )
        self.trail = scene.add_line_segments(
            "/trail", _segments(np.zeros((2, 3))), (200, 30, 40), thickness=0.01
        )
        self.horizon = scene.add_line_segments(
            "/horizon", _segments(np.zeros((2, 3))), _GREEN, thickness=0.014
        )
        self.horizon_nodes = scene.add_point_cloud(
            "/horizon_nodes",
            np.zeros((1, 3), np.float32),
            np.array([_GREEN], np.uint8),
            point_size=0.035,
            point_shape="circle",
            precision="float32",
        )
        self._estimated: dict[int, Any] = {}
        self._trail: list[np.ndarray] = []
        self._trail_from = 0
        view = center + np.array([-0.15 * side, -0.45 * side, 0.35 * side])
        server.initial_camera.position = tuple(view)
        server.initial_camera.look_at = (center[0], center[1], 0.5)
        server.initial_camera.up = (0.0, 0.0, 1.0)

    def clear(self) -> None:
        """Forget the flown trail and the estimated markers (after a reset)."""
        self._trail = []
        self._trail_from = 0
        self.trail.points = _segments(np.zeros((2, 3)))
        for h in self._estimated.values():
            h.remove()
        self._estimated = {}

    def update(self, loop: Any) -> None:
        s = loop.world.state()
        p, q = s[0:3], s[3:7]
        self.vehicle.position = p
        self.vehicle.wxyz = q
        t = loop.time
        self.target.position = np.asarray(loop.reference(np.array([t]))[0]).reshape(3)
        # The flown trail from the log (every cycle), thinned to 1 cm steps.
        rows = loop.log.rows.get("p_true", [])
        fresh = False
        for q_p in rows[self._trail_from :]:
            if not self._trail or np.linalg.norm(q_p - self._trail[-1]) > 0.01:
                self._trail.append(np.array(q_p, dtype=float))
                fresh = True
        self._trail_from = len(rows)
        if fresh:
            if len(self._trail) > _TRAIL_MAX:
                self._trail = self._trail[-_TRAIL_MAX:]
            self.trail.points = _segments(np.array(self._trail))
        ctl = loop.controller
        if loop.cycles:
            X = ctl.predicted_states()[:, :3]
            vis = ctl.predicted_visible()
            ok = vis + 1e-6 >= ctl.min_visible if ctl.perception else np.ones(len(vis), bool)
            colors = np.where(ok[:, None], _GREEN, _ORANGE).astype(np.uint8)
            self.horizon.points = _segments(X)
            seg_colors = np.stack([colors[:-1], colors[1:]], axis=1)
            self.horizon.colors = seg_colors
            self.horizon_nodes.points = X.astype(np.float32)
            self.horizon_nodes.colors = colors
        self._update_estimated(loop)

    def _update_estimated(self, loop: Any) -> None:
        est = loop.estimator
        if est is None:
            return
        ids = est.marker_ids()
        if len(ids) == 0:
            return
        pos = est.marker_positions()
        cov = est.marker_covariances()
        scene = self.server.scene
        for i, mid in enumerate(ids.tolist()):
            P = 0.5 * (cov[i, :3, :3] + cov[i, :3, :3].T)
            w, V = np.linalg.eigh(P)
            if np.linalg.det(V) < 0:
                V[:, 0] = -V[:, 0]
            radii = 3.0 * np.sqrt(np.maximum(w, 0.0)) + 0.004
            h = self._estimated.get(mid)
            if h is None:
                h = scene.add_icosphere(
                    f"/estimated/m{mid}",
                    radius=1.0,
                    color=(150, 60, 200),
                    subdivisions=2,
                    opacity=0.45,
                    cast_shadow=False,
                )
                self._estimated[mid] = h
            h.position = pos[i]
            h.wxyz = matrix_to_quat(V)
            h.scale = tuple(float(r) for r in radii)


def camera_image(loop: Any, max_width: int = 480) -> np.ndarray:
    """The onboard camera's last frame (RGB) with the detected corners and ids drawn.

    Rendered mode: the image the detector saw. Geometric mode: a drawn projection of the tags at
    the true pose (the geometric camera renders nothing). Detected corners in green (corner 0
    marked), ids in yellow.
    """
    cam = loop.platform.camera
    W, H = cam.width, cam.height
    scale = min(1.0, max_width / W)
    size = (round(W * scale), round(H * scale))
    image = getattr(loop.camera, "last_image", None)
    if image is not None:
        rgb = cv2.cvtColor(np.asarray(image), cv2.COLOR_GRAY2RGB)
        if scale < 1.0:
            rgb = cv2.resize(rgb, size, interpolation=cv2.INTER_AREA)
        title = "rendered camera"
    else:
        rgb = _drawn_projection(loop, scale, size)
        title = "geometric camera: drawn projection"
    obs = getattr(loop, "last_observations", [])
    for o in obs:
        c = np.asarray(o.corners, dtype=float).reshape(4, 2) * scale
        pts = np.round(c).astype(np.int32).reshape(-1, 1, 2)
        cv2.polylines(rgb, [pts], True, (0, 220, 0), 2, cv2.LINE_AA)
        cv2.circle(rgb, tuple(int(v) for v in pts[0, 0]), 4, (255, 40, 40), -1, cv2.LINE_AA)
        ctr = tuple(int(v) for v in c.mean(axis=0))
        cv2.putText(rgb, str(o.id), ctr, cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 0, 0), 3, cv2.LINE_AA)
        cv2.putText(rgb, str(o.id), ctr, cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 220, 0), 1)
    t = getattr(loop, "last_frame_time", 0.0)
    label = f"{title}  t={t:.2f} s  {len(obs)} detected"
    cv2.putText(
        rgb, label, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA
    )
    return rgb


def _drawn_projection(loop: Any, scale: float, size: tuple[int, int]) -> np.ndarray:
    """The tags seen from the camera at the true pose, warped from their images (pinhole), at
    ``scale`` times the camera's resolution. Each tag is warped into its bounding box only."""
    cam = loop.platform.camera
    W, H = size
    out = np.full((H, W, 3), 96, np.uint8)
    s = loop.world.state()
    R_WB = quat_to_matrix(s[3:7])
    R_WC = R_WB @ np.asarray(cam.R_BC)
    p_WC = s[0:3] + R_WB @ np.asarray(cam.position)
    K = cam.intrinsics() * np.array([[scale], [scale], [1.0]])
    markers = loop.scenario.markers
    h = 0.5 * full_side(markers.size)
    local = np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])  # image TL TR BR BL
    for m in markers.items:
        pw = np.asarray(m.position) + local @ m.rotation.T
        pc = (pw - p_WC) @ R_WC
        if np.any(pc[:, 2] < 0.05):
            continue
        uv = (pc @ K.T)[:, :2] / pc[:, 2:3]
        x0, y0 = np.floor(uv.min(axis=0)).astype(int)
        x1, y1 = np.ceil(uv.max(axis=0)).astype(int)
        x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, W), min(y1, H)
        if x1 <= x0 or y1 <= y0:
            continue
        tag = tag_image(m.id, pixels_per_cell=8)
        n = tag.shape[0]
        src = np.array([[0, 0], [n, 0], [n, n], [0, n]], np.float32)
        Hm = cv2.getPerspectiveTransform(src, (uv - [x0, y0]).astype(np.float32))
        # Tag pixels are 0 or 255: 128 marks "outside the tag" without a second warp.
        warped = cv2.warpPerspective(
            tag, Hm, (x1 - x0, y1 - y0), flags=cv2.INTER_NEAREST, borderValue=128
        )
        roi = out[y0:y1, x0:x1]
        sel = warped != 128
        roi[sel] = warped[sel, None]
    return out
