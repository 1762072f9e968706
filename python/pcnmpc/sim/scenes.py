"""Random scenes: seeded, feasible marker-tracking scenarios for any platform file.

:func:`generate_scene` draws, from one seed, a scenario that the scenario loader accepts
(formats.md): a marker field (one tag size in 0.1-0.3 m; on the floor for a camera that looks down,
on a wall for one that looks ahead; each tag tilted by 0-60 deg off its surface and rotated about
its normal; clusters along a path with gaps between them), a motion reference that leaves the
markers (a controller without the perception terms loses them) and a *witness*: a flyable path
(a smooth two-waypoint trajectory like the reference, level attitude) along which at least
``n_min`` markers are in view at every instant. Both facts are checked geometrically with the
platform's camera model when the scene is generated:

- along the witness, a marker counts only when its four corners are inside the inner ``kappa`` of
  the field of view (``kappa`` = 0.75 in tan units), its shortest side is at least ``min_side_px``
  (15 px) and it is seen at most ``max_view_deg`` (60 deg) off its normal: stricter than the
  detector (whole tag in the image, 10 px, 75 deg), so that the attitude a real flight needs to
  follow the witness does not break it;
- along the reference flown level, fewer than ``n_min`` marker centres are inside the FoV (the
  ground-truth count of ``summary.json``, looser than any detector) for at least
  ``baseline_loss_s`` (1 s): a controller without the perception terms loses the markers.

A draw that fails either check is redrawn (a bounded number of times, then an error): every scene
returned is feasible. The scene is a pure function of the seed and the platform file.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from ..config import PlatformConfig, load_platform
from ..errors import ConfigError
from ..rotations import matrix_to_rpy_deg

__all__ = [
    "GeneratedScene",
    "SceneSettings",
    "generate_scene",
    "scene_scenario",
    "scene_yaml",
    "visible_mask",
    "write_scene",
]

_MARKER_ID_MAX = 586  # tag36h11


@dataclass(frozen=True)
class SceneSettings:
    """What a generated scene looks like (the defaults make 6-8 s scenes).

    Attributes:
        n_min: markers to keep in view (the scenario's ``controller.min_visible``).
        size_range: side of the black square of the tags, m (one size per scene).
        tilt_max_deg: largest tilt of a tag off its surface (floor or wall).
        speed_range: mean speed of the reference, m/s.
        distance_range: length of the reference, m.
        settle_s: time after the reference ends (the scenario lasts reference + settle).
        duration_max: cap of the scenario duration, s.
        max_markers: at most this many markers (also the filter's capacity in the scenario).
        kappa: fraction of the FoV (tan units) a counted marker's corners must be inside, witness.
        min_side_px: smallest tag side along the witness, px.
        max_view_deg: largest angle between a tag's normal and the line of sight, witness.
        baseline_loss_s: the reference flown level must see fewer than n_min marker centres in
            its FoV for this long.
        dt: time step of the geometric checks, s.
        attempts: redraws before giving up.
    """

    n_min: int = 2
    size_range: tuple[float, float] = (0.1, 0.3)
    tilt_max_deg: float = 60.0
    speed_range: tuple[float, float] = (0.45, 0.7)
    distance_range: tuple[float, float] = (2.0, 3.2)
    settle_s: float = 2.0
    duration_max: float = 8.0
    max_markers: int = 24
    kappa: float = 0.75
    min_side_px: float = 15.0
    max_view_deg: float = 60.0
    baseline_loss_s: float = 1.0
    dt: float = 0.05
    attempts: int = 200

    def __post_init__(self) -> None:
        lo, hi = self.size_range
        if not (0.0 < lo <= hi):
            raise ValueError("SceneSettings.size_range: need 0 < min <= max")
        if self.n_min < 1 or self.n_min > self.max_markers:
            raise ValueError("SceneSettings.n_min: need 1 <= n_min <= max_markers")
        if not 0.0 < self.kappa <= 1.0:
            raise ValueError("SceneSettings.kappa must be in (0, 1]")
        if not 0.0 <= self.tilt_max_deg < 90.0:
            raise ValueError("SceneSettings.tilt_max_deg must be in [0, 90)")


@dataclass(frozen=True, eq=False)
class GeneratedScene:
    """A generated scenario and the evidence of its feasibility.

    Attributes:
        scenario: the scenario mapping (``pcnmpc.config.load_scenario`` accepts it).
        kind: ``floor`` (camera looks down) or ``wall`` (camera looks ahead).
        t: sample times of the checks, s.
        witness_position, witness_yaw: the flyable path that keeps ``n_min`` in view (level).
        witness_count: markers counted along it (robust gates), per sample.
        reference_count: marker centres in the FoV along the reference flown level.
        attempt: which draw of the seed passed (0 = the first).
    """

    scenario: dict[str, Any]
    kind: str
    t: np.ndarray
    witness_position: np.ndarray
    witness_yaw: np.ndarray
    witness_count: np.ndarray
    reference_count: np.ndarray
    attempt: int

    @property
    def n_markers(self) -> int:
        return len(self.scenario["markers"]["items"])

    def baseline_loss_s(self, n_min: int | None = None) -> float:
        """Time the level reference sees fewer than ``n_min`` marker centres."""
        n = int(self.scenario["controller"]["min_visible"] if n_min is None else n_min)
        return float(np.sum(self.reference_count < n) * (self.t[1] - self.t[0]))


# ------------------------------------------------------------------------------------ geometry


def _rz(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _frame_with_normal(n: np.ndarray, spin: float) -> np.ndarray:
    """A marker frame whose z is the unit normal ``n``, rotated by ``spin`` about it."""
    n = n / np.linalg.norm(n)
    a = np.array([0.0, 0.0, 1.0]) if abs(n[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    x = np.cross(a, n)
    x /= np.linalg.norm(x)
    y = np.cross(n, x)
    base = np.column_stack([x, y, n])
    return base @ _rz(spin)


def _quintic(s: np.ndarray) -> np.ndarray:
    """0 -> 1 with zero end velocity and acceleration (the reference's segment shape)."""
    s = np.clip(s, 0.0, 1.0)
    return s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)


def _corners(size: float, R: np.ndarray, p: np.ndarray) -> np.ndarray:
    h = 0.5 * size
    local = np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])
    return p + local @ R.T


def visible_mask(
    platform: PlatformConfig,
    position: np.ndarray,
    yaw: float,
    corners: np.ndarray,
    normals: np.ndarray,
    *,
    kappa: float = 1.0,
    min_side_px: float = 10.0,
    max_view_deg: float = 75.0,
    min_depth: float = 0.2,
    R_WB: np.ndarray | None = None,
) -> np.ndarray:
    """Which markers (corners (m, 4, 3), unit normals (m, 3), world) a level body sees.

    A marker is seen when all four corners are ``min_depth`` in front of the camera and inside
    ``kappa`` times the FoV (tan units), its shortest projected side is at least ``min_side_px``
    and the angle between its normal and the line of sight is at most ``max_view_deg``. The body
    is level with the given yaw unless ``R_WB`` is given.
    """
    R = _rz(yaw) if R_WB is None else np.asarray(R_WB, dtype=float)
    return _track(
        platform,
        np.asarray(position, dtype=float)[None],
        R[None],
        corners,
        normals,
        kappa=kappa,
        min_side_px=min_side_px,
        max_view_deg=max_view_deg,
        min_depth=min_depth,
    )[0]


def _track(
    platform: PlatformConfig,
    positions: np.ndarray,
    rotations: np.ndarray,
    corners: np.ndarray,
    normals: np.ndarray,
    *,
    kappa: float,
    min_side_px: float,
    max_view_deg: float,
    min_depth: float,
) -> np.ndarray:
    """:func:`visible_mask` along body poses (positions (n, 3), rotations (n, 3, 3)): (n, m)."""
    cam = platform.camera
    corners = np.asarray(corners, dtype=float).reshape(-1, 4, 3)
    n, m = len(positions), len(corners)
    if m == 0:
        return np.zeros((n, 0), dtype=bool)
    R_WC = rotations @ cam.R_BC  # (n, 3, 3)
    p_WC = positions + rotations @ cam.position  # (n, 3)
    c = np.einsum("nmki,nij->nmkj", corners[None] - p_WC[:, None, None, :], R_WC)
    z = c[..., 2]
    ok = (z > min_depth).all(axis=2)
    zs = np.where(z > min_depth, z, 1.0)
    x, y = c[..., 0] / zs, c[..., 1] / zs
    ok &= (np.abs(x) <= kappa * cam.tan_half_h).all(axis=2)
    ok &= (np.abs(y) <= kappa * cam.tan_half_v).all(axis=2)
    px = cam.focal_px * np.stack([x, y], axis=-1)  # (n, m, 4, 2)
    sides = np.linalg.norm(px - np.roll(px, 1, axis=2), axis=-1).min(axis=2)
    ok &= sides >= min_side_px
    los = p_WC[:, None, :] - corners.mean(axis=1)[None]  # (n, m, 3)
    cosv = np.einsum("mi,nmi->nm", normals, los) / np.maximum(np.linalg.norm(los, axis=2), 1e-9)
    ok &= cosv >= math.cos(math.radians(max_view_deg))
    return ok


# ------------------------------------------------------------------------------------ the draw


@dataclass
class _Draw:
    """One attempt's geometry (internal)."""

    kind: str
    size: float
    p0: np.ndarray
    yaw0: float
    ref_goal: np.ndarray
    ref_yaw_goal: float
    wit_goal: np.ndarray
    wit_yaw_goal: float
    t_ref: float
    duration: float
    surface_point: np.ndarray  # a point of the surface plane (floor or wall)
    surface_normal: np.ndarray  # its unit normal, towards the vehicle
    centres: list[np.ndarray] = field(default_factory=list)
    rotations: list[np.ndarray] = field(default_factory=list)

    def path(self, t: np.ndarray, witness: bool) -> tuple[np.ndarray, np.ndarray]:
        s = _quintic(t / self.t_ref)[:, None]
        goal, yaw_goal = (
            (self.wit_goal, self.wit_yaw_goal) if witness else (self.ref_goal, self.ref_yaw_goal)
        )
        return self.p0 + s * (goal - self.p0), self.yaw0 + s[:, 0] * (yaw_goal - self.yaw0)


def _camera_axis(platform: PlatformConfig) -> np.ndarray:
    return platform.camera.R_BC[:, 2].copy()  # optical axis in the body frame


def _kind(platform: PlatformConfig) -> str:
    return "floor" if _camera_axis(platform)[2] < -0.5 else "wall"


def _ray_hit(d: _Draw, origin: np.ndarray, ray: np.ndarray) -> np.ndarray | None:
    den = float(ray @ d.surface_normal)
    if den > -1e-6:  # parallel or pointing away from the surface
        return None
    lam = float((d.surface_point - origin) @ d.surface_normal) / den
    return origin + lam * ray if lam > 0.0 else None


def _draw(platform: PlatformConfig, st: SceneSettings, rng: np.random.Generator) -> _Draw:
    cam = platform.camera
    kind = _kind(platform)
    size = float(rng.uniform(*st.size_range))
    # Distance to the marker surface at which a tag is still min_side_px across (with slack).
    depth_max = size * cam.focal_px / (1.6 * st.min_side_px)
    yaw0 = float(rng.uniform(-math.pi, math.pi))
    length = float(rng.uniform(*st.distance_range))
    speed = float(rng.uniform(*st.speed_range))
    t_ref = max(2.5, length / speed)
    duration = min(st.duration_max, t_ref + st.settle_s)
    t_ref = min(t_ref, duration - 1.0)
    side = float(rng.choice([-1.0, 1.0]))
    if kind == "floor":
        h = float(rng.uniform(0.8, max(0.85, min(1.5, 0.8 * depth_max))))
        p0 = np.array([0.0, 0.0, h])
        direction = float(rng.uniform(-math.pi, math.pi))
        e = np.array([math.cos(direction), math.sin(direction), 0.0])
        e_perp = np.array([-e[1], e[0], 0.0]) * side
        ref_goal = p0 + length * e
        # The witness ends beside the reference: the markers under it are out of the reference's
        # view (half footprint h tan(fov/2)), at a lateral offset a controller can afford.
        half = h * min(cam.tan_half_h, cam.tan_half_v)
        offset = float(rng.uniform(0.9, 1.3)) * half
        wit_goal = ref_goal + offset * e_perp
        return _Draw(
            kind,
            size,
            p0,
            yaw0,
            ref_goal,
            yaw0,
            wit_goal,
            yaw0,
            t_ref,
            duration,
            np.zeros(3),
            np.array([0.0, 0.0, 1.0]),
        )
    # Wall: the camera looks ahead (horizontally); the wall faces the start at distance D. The
    # reference slides along it and turns away (yaw by 60-100 deg); the witness keeps facing it.
    h = float(rng.uniform(1.0, 1.5))
    p0 = np.array([0.0, 0.0, h])
    a = _camera_axis(platform)
    a_h = np.array([a[0], a[1], 0.0])
    if np.linalg.norm(a_h) < 1e-6:
        raise ConfigError(platform.source, "camera", "scene generator: camera looks straight up")
    a_h /= np.linalg.norm(a_h)
    dW = _rz(yaw0) @ a_h
    D = float(rng.uniform(1.8, max(1.9, min(3.2, 0.85 * depth_max))))
    e_perp = np.array([-dW[1], dW[0], 0.0]) * side
    ref_goal = p0 + length * e_perp + float(rng.uniform(-0.4, 0.3)) * dW
    turn = math.radians(float(rng.uniform(60.0, 100.0))) * side
    return _Draw(
        kind,
        size,
        p0,
        yaw0,
        ref_goal,
        yaw0 + turn,
        ref_goal.copy(),
        yaw0,
        t_ref,
        duration,
        p0 + D * dW,
        -dW,
    )


def _place(
    d: _Draw,
    st: SceneSettings,
    rng: np.random.Generator,
    target: np.ndarray,
    viewer: np.ndarray,
) -> bool:
    """Add one marker near ``target`` on the surface, tilted towards ``viewer``; False if it
    would overlap another."""
    n0 = d.surface_normal
    min_gap = 1.6 * d.size
    if any(np.linalg.norm(c - target) < min_gap for c in d.centres):
        return False
    # Tilt: 0 for a third of the tags, else up to tilt_max, about an axis of the surface chosen
    # so that the tag turns towards the viewer (never away from it).
    tilt = 0.0 if rng.random() < 1.0 / 3.0 else math.radians(rng.uniform(0.0, st.tilt_max_deg))
    to_view = viewer - target
    lateral = to_view - (to_view @ n0) * n0
    if np.linalg.norm(lateral) < 1e-6:
        lateral = _frame_with_normal(n0, float(rng.uniform(0, 2 * math.pi)))[:, 0]
    lateral /= np.linalg.norm(lateral)
    n = math.cos(tilt) * n0 + math.sin(tilt) * lateral
    R = _frame_with_normal(n, float(rng.uniform(0.0, 2.0 * math.pi)))
    # Lift a tilted tag so that its lowest point sits on the surface (a tag on a ramp).
    centre = target + (0.5 * d.size * 1.25 * math.sin(tilt) + 0.002) * n0
    d.centres.append(centre)
    d.rotations.append(R)
    return True


def _arrays(d: _Draw) -> tuple[np.ndarray, np.ndarray]:
    if not d.centres:
        return np.zeros((0, 4, 3)), np.zeros((0, 3))
    corners = np.array(
        [_corners(d.size, R, c) for R, c in zip(d.rotations, d.centres, strict=True)]
    )
    normals = np.array([R[:, 2] for R in d.rotations])
    return corners, normals


def _kw(st: SceneSettings, witness: bool) -> dict[str, float]:
    if witness:
        return dict(
            kappa=st.kappa, min_side_px=st.min_side_px, max_view_deg=st.max_view_deg, min_depth=0.2
        )
    return dict(kappa=1.0, min_side_px=0.0, max_view_deg=180.0, min_depth=1e-6)


def _visible(
    platform: PlatformConfig,
    d: _Draw,
    st: SceneSettings,
    t: np.ndarray,
    witness: bool,
    markers: slice = slice(None),
) -> np.ndarray:
    """(n_times, n_markers) visibility along the witness or the reference (level)."""
    corners, normals = _arrays(d)
    corners, normals = corners[markers], normals[markers]
    if not witness:
        # The reference is judged as the runs' metric judges a flight (summary.json
        # min_visible): a marker counts when its centre is inside the FoV, in front.
        corners = np.repeat(corners.mean(axis=1, keepdims=True), 4, axis=1)
    pos, yaw = d.path(t, witness)
    rot = np.array([_rz(float(y)) for y in yaw]).reshape(-1, 3, 3)
    return _track(platform, pos, rot, corners, normals, **_kw(st, witness))


def _counts(
    platform: PlatformConfig, d: _Draw, st: SceneSettings, t: np.ndarray, witness: bool
) -> np.ndarray:
    return _visible(platform, d, st, t, witness).sum(axis=1)


def _view_target(
    platform: PlatformConfig, d: _Draw, p: np.ndarray, yaw: float, rng: np.random.Generator
) -> np.ndarray | None:
    """A point of the marker surface inside the inner part of the view from a level body."""
    cam = platform.camera
    R = _rz(yaw)
    origin = p + R @ cam.position
    u = float(rng.uniform(-0.5, 0.5)) * cam.tan_half_h
    v = float(rng.uniform(-0.5, 0.5)) * cam.tan_half_v
    ray = R @ cam.R_BC @ np.array([u, v, 1.0])
    return _ray_hit(d, origin, ray / np.linalg.norm(ray))


def _populate(
    platform: PlatformConfig, d: _Draw, st: SceneSettings, rng: np.random.Generator
) -> bool:
    """Clusters along the witness with gaps, then repairs until the witness keeps n_min."""
    t = np.arange(0.0, d.duration + 1e-9, st.dt)
    pos, yaw = d.path(t, witness=True)
    # Clusters: every 0.6-1.4 s of the witness, 1-4 tags around one view point; a third skipped
    # (a gap the repair below fills with just enough tags).
    tc = 0.0
    while tc <= d.duration:
        if tc == 0.0 or rng.random() > 1.0 / 3.0:
            k = min(len(t) - 1, int(round(tc / st.dt)))
            centre = _view_target(platform, d, pos[k], float(yaw[k]), rng)
            if centre is not None:
                for _ in range(int(rng.integers(1, 5))):
                    jitter = rng.normal(0.0, 0.25, size=3)
                    jitter -= (jitter @ d.surface_normal) * d.surface_normal
                    if len(d.centres) < st.max_markers:
                        _place(d, st, rng, centre + jitter, pos[k])
        tc += float(rng.uniform(0.6, 1.4))
    # Repair: where the witness counts fewer than n_min, add a tag in the view a little later
    # (so that it serves the following samples too), until every sample is covered.
    counts = _counts(platform, d, st, t, witness=True)
    for _ in range(4 * st.max_markers):
        short = np.flatnonzero(counts < st.n_min)
        if short.size == 0:
            return True
        if len(d.centres) >= st.max_markers:
            return False
        k = int(short[0])
        ahead = min(len(t) - 1, k + int(rng.integers(0, max(1, round(0.4 / st.dt)))))
        for _ in range(30):
            target = _view_target(platform, d, pos[ahead], float(yaw[ahead]), rng)
            if target is None or not _place(d, st, rng, target, pos[ahead]):
                continue
            track = _visible(platform, d, st, t, True, slice(-1, None))[:, 0]
            if track[k]:
                counts = counts + track
                break
            d.centres.pop()
            d.rotations.pop()
    return False


# ------------------------------------------------------------------------------------ public


def _load(platform: str | Path | Mapping[str, Any] | PlatformConfig) -> tuple[PlatformConfig, Any]:
    """The platform and what the scenario's ``platform:`` field should say."""
    if isinstance(platform, PlatformConfig):
        if platform.source is None or not Path(platform.source).is_file():
            raise ConfigError(platform.source, "platform", "scene generator: needs a platform file")
        return platform, str(Path(platform.source).resolve())
    if isinstance(platform, Mapping):
        return load_platform(platform), dict(platform)
    path = Path(platform)
    if not path.is_file():
        from ..resources import models_dir

        bundled = models_dir() / f"{platform}.yaml"
        if bundled.is_file():
            path = bundled
    return load_platform(path), str(path.resolve())


def generate_scene(
    seed: int,
    platform: str | Path | Mapping[str, Any] | PlatformConfig,
    settings: SceneSettings | None = None,
    **changes: Any,
) -> GeneratedScene:
    """A feasible random scenario for ``platform`` (a file, a bundled name or a mapping).

    ``changes`` override fields of ``settings`` (e.g. ``n_min=3``). Raises ConfigError when no
    feasible scene is found within ``settings.attempts`` draws (e.g. a camera that cannot see
    a 0.1 m tag at any flyable distance).
    """
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ConfigError(None, "seed", f"expected an integer >= 0, got {seed!r}")
    st = replace(settings or SceneSettings(), **changes)
    plat, plat_field = _load(platform)
    rng = np.random.default_rng([int(seed), 0x5CE9E])
    for attempt in range(st.attempts):
        d = _draw(plat, st, rng)
        if not _populate(plat, d, st, rng):
            continue
        t = np.arange(0.0, d.duration + 1e-9, st.dt)
        ref_counts = _counts(plat, d, st, t, witness=False)
        if np.sum(ref_counts < st.n_min) * st.dt < st.baseline_loss_s:
            continue  # the reference keeps its markers anyway: not a test of perception
        wit_counts = _counts(plat, d, st, t, witness=True)
        wit_pos, wit_yaw = d.path(t, witness=True)
        scenario = _scenario(seed, plat, plat_field, d, st, rng)
        return GeneratedScene(
            scenario, d.kind, t, wit_pos, wit_yaw, wit_counts, ref_counts, attempt
        )
    raise ConfigError(
        plat.source,
        "camera",
        f"scene generator: no feasible scene for seed {seed} in {st.attempts} draws",
    )


def _scenario(
    seed: int,
    plat: PlatformConfig,
    plat_field: Any,
    d: _Draw,
    st: SceneSettings,
    rng: np.random.Generator,
) -> dict[str, Any]:
    ids = sorted(int(i) for i in rng.choice(_MARKER_ID_MAX + 1, size=len(d.centres), replace=False))
    order = rng.permutation(len(d.centres))
    items = []
    for mid, j in zip(ids, order, strict=True):
        c = d.centres[int(j)]
        items.append(
            {
                "id": mid,
                "position": [round(float(v), 4) for v in c],
                "rpy_deg": [round(float(a), 4) for a in matrix_to_rpy_deg(d.rotations[int(j)])],
            }
        )

    def wp(t: float, p: np.ndarray, yaw: float) -> dict[str, Any]:
        return {
            "t": round(t, 4),
            "position": [round(float(v), 4) for v in p],
            "yaw_deg": round(math.degrees(yaw), 3),
        }

    return {
        "name": f"scene_{plat.name}_{seed}",
        "platform": plat_field,
        "duration": round(d.duration, 3),
        "seed": int(seed),
        "camera_mode": "geometric",
        "estimator": "eskf",
        "initial": {
            "position": [round(float(v), 4) for v in d.p0],
            "yaw_deg": round(math.degrees(d.yaw0), 3),
        },
        "markers": {"size": round(d.size, 4), "family": "tag36h11", "items": items},
        "reference": {
            "waypoints": [
                wp(0.0, d.p0, d.yaw0),
                wp(d.t_ref, d.ref_goal, d.ref_yaw_goal),
            ]
        },
        "controller": {"min_visible": int(st.n_min)},
        "estimator_settings": {"max_markers": max(16, len(items))},
    }


def scene_scenario(
    seed: int, platform: str | Path | Mapping[str, Any] | PlatformConfig, **changes: Any
) -> dict[str, Any]:
    """Only the scenario mapping of :func:`generate_scene`."""
    return generate_scene(seed, platform, **changes).scenario


def scene_yaml(
    scene: GeneratedScene | Mapping[str, Any], *, relative_to: Path | None = None
) -> str:
    """The scenario as YAML text; a platform path is made relative to ``relative_to`` (a folder)."""
    import os

    import yaml

    data = dict(scene.scenario if isinstance(scene, GeneratedScene) else scene)
    if relative_to is not None and isinstance(data.get("platform"), str):
        data["platform"] = os.path.relpath(data["platform"], Path(relative_to).resolve())
    head = "# Generated by pcnmpc.sim.scenes (pcnmpc scene SEED --platform FILE).\n"
    return head + yaml.safe_dump(data, sort_keys=False, default_flow_style=None, width=100)


def write_scene(path: str | Path, scene: GeneratedScene | Mapping[str, Any]) -> Path:
    """Write the scenario atomically (platform path relative to the file's folder)."""
    from ..io import atomic_write_text

    out = Path(path)
    atomic_write_text(out, scene_yaml(scene, relative_to=out.resolve().parent))
    return out
