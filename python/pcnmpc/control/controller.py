"""Perception-constrained RTI N-MPC (paper eq. 19) at motor level: the Python face of the C++ core.

>>> ctl = Controller(load_platform("models/quadrotor.yaml"), {"horizon": 2.0, "nodes": 25})
>>> ctl.set_reference_function(WaypointTrajectory([0, 5], [[0, 0, 1], [2, 0, 1]]))
>>> ctl.set_markers(marker_positions, traces=filter_traces)
>>> thrusts = ctl.step(t, x_measured)   # every control period (1 / rate)
>>> ctl.weights.vision = 10.0           # any tunable, between two steps, without a rebuild

The visible-count constraint enters the QP as soft rows on the visibility margins of the markers
with the largest margins (``count_model = "margin"``, the default: robust under RTI; a marker counts
when its whole tag is in the image, see ``marker_size`` and ``fov_margin``), or as the paper's single
row on the sum of sigmoids (``"sigmoid"``). Perception-only regularisation keeps the plan honest
(``view_rate_weight``, ``tilt_limit``; see ``cpp/include/pcnmpc/rti.hpp``).

State layout (13 + np): ``[p, q (w x y z), v (world), w (body), gamma]``. The thrust command is
``gamma_0 + u_0 / rate`` clipped to the thrust bounds: the planned thrust at the next tick (gamma is
piecewise linear in the plan). A failed QP is reported in ``stats`` and the previous plan (else a
bounded-rate move towards hover) is flown instead; the command is never NaN nor out of bounds.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from .. import _core
from ..config import ControllerConfig, PlatformConfig, controller_config
from ..errors import ConfigError
from ..rotations import yaw_to_quaternion
from .reference import WaypointTrajectory

__all__ = ["Controller", "ControllerStats", "ControllerWeights"]

ReferenceFunction = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]]

_VECTOR_WEIGHTS = ("position", "velocity", "orientation", "angular_velocity")
_SCALAR_WEIGHTS = ("thrust", "input", "vision")
_NO_NORMALS = np.zeros((0, 3))  # set_markers without normals (never written)
_NO_NORMALS.flags.writeable = False


@dataclass(frozen=True)
class ControllerStats:
    """Snapshot of the last control step."""

    status: str  # success | qp_failure | non_finite | invalid_input
    qp_status: str
    qp_iterations: int
    prepare_us: float
    feedback_us: float
    res_stat: float
    res_eq: float
    res_ineq: float
    res_comp: float
    defect_max: float
    slack_max: float  # largest predicted deficit n_min - smooth count over the nodes (markers)
    margin_slack_max: float  # margin model: largest margin-row slack of the QP (tan units)
    # The QP's largest slack of the visible-count rows, whichever the count model: the margin rows'
    # (tan units) or the sigmoid row's (markers).
    count_slack_max: float
    visible_now: float
    visible_predicted_min: float
    fallback: bool
    consecutive_failures: int
    message: str

    @property
    def solve_us(self) -> float:
        return self.prepare_us + self.feedback_us

    @property
    def ok(self) -> bool:
        return self.status == "success"


class ControllerWeights:
    """Live view of the cost weights: ``ctl.weights.vision = 10`` takes effect at the next step.

    Vector weights (position, velocity, orientation, angular_velocity) take 3 values or one.
    """

    def __init__(self, ctl: Controller) -> None:
        object.__setattr__(self, "_ctl", ctl)

    def __getattr__(self, name: str) -> Any:
        if name in _VECTOR_WEIGHTS or name in _SCALAR_WEIGHTS:
            value = getattr(self._ctl._settings_read().weights, name)
            return np.array(value, dtype=float) if name in _VECTOR_WEIGHTS else float(value)
        raise AttributeError(name)

    def __setattr__(self, name: str, value: Any) -> None:
        self._ctl.set_weight(name, value)

    def as_dict(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in _VECTOR_WEIGHTS + _SCALAR_WEIGHTS}

    def __repr__(self) -> str:
        return f"ControllerWeights({self.as_dict()})"


def _as_platform_model(platform: Any) -> tuple[_core.Platform, np.ndarray]:
    if isinstance(platform, PlatformConfig):
        model = platform.model()
    elif isinstance(platform, _core.Platform):
        model = platform
    elif isinstance(platform, _core.PlatformParams):
        model = _core.Platform(platform)
    else:
        raise TypeError("platform must be a PlatformConfig, _core.PlatformParams or _core.Platform")
    hover = np.asarray(model.hover_thrusts(), dtype=float)
    if hover.size != model.nu:
        raise ConfigError(None, "platform", "hover is infeasible within the thrust bounds")
    return model, hover


def _as_controller_config(settings: Any) -> ControllerConfig:
    if settings is None:
        return ControllerConfig()
    if isinstance(settings, ControllerConfig):
        return settings
    if isinstance(settings, Mapping):
        return controller_config(settings, "controller settings")
    raise TypeError("settings must be a ControllerConfig, a mapping (formats.md) or None")


class Controller:
    """RTI N-MPC of paper eq. 19 with the perception terms of Sec. IV.

    Args:
        platform: a ``PlatformConfig`` (``load_platform``), ``_core.PlatformParams`` or
            ``_core.Platform``.
        settings: the ``controller:`` section of a scenario (mapping as in formats.md, or a
            ``ControllerConfig``); defaults otherwise.
        max_markers: marker capacity (markers are run-time parameters; up to this many).
        marker_size: side (m) of the square tags; a marker counts as visible only when its whole
            tag is in the image (``marker_radius = marker_size / sqrt(2)``). None: a radius of
            0.18 m (tags up to 0.25 m).
        thrust_state: where gamma_0 comes from. "command" (default): the controller's own last
            command, as in the paper (the motors are assumed to follow it; a motor lag is then
            model error the feedback absorbs). "measured": the thrusts in the given state (only for
            motors without lag: feeding back lagging thrusts slows the thrust dynamics down
            and destabilises the loop).
    """

    def __init__(
        self,
        platform: Any,
        settings: Mapping[str, Any] | ControllerConfig | None = None,
        *,
        max_markers: int = 16,
        marker_size: float | None = None,
        thrust_state: str = "command",
    ) -> None:
        if thrust_state not in ("command", "measured"):
            raise ValueError('thrust_state must be "command" or "measured"')
        self.thrust_state = thrust_state
        self._model, self._hover = _as_platform_model(platform)
        cfg = _as_controller_config(settings)
        if not (isinstance(max_markers, int) and max_markers >= 0):
            raise ValueError("max_markers must be a non-negative integer")
        s = _core.RtiSettings()
        s.N = int(cfg.nodes)
        s.T = float(cfg.horizon)
        s.max_markers = max_markers
        s.dt_command = 1.0 / float(cfg.rate)
        s.perception = bool(cfg.perception)
        s.n_min = float(cfg.min_visible)
        s.n_max = math.inf if cfg.max_visible is None else float(cfg.max_visible)
        s.mu = float(cfg.quality_decay)
        s.swing = float(cfg.count_swing)
        v = s.visibility
        v.nu = float(cfg.steepness)
        s.visibility = v
        if marker_size is not None:
            size = float(marker_size)
            if not (math.isfinite(size) and size >= 0.0):
                raise ValueError("marker_size must be finite and >= 0")
            v.marker_radius = size / math.sqrt(2.0)
            s.visibility = v
        w = s.weights
        for k in _VECTOR_WEIGHTS:
            setattr(w, k, np.asarray(getattr(cfg.weights, k), dtype=float))
        for k in _SCALAR_WEIGHTS:
            setattr(w, k, float(getattr(cfg.weights, k)))
        s.weights = w
        self._rti = _core.RtiController(self._model, s)
        self.config = cfg
        self.N = self._rti.N
        self.dt = self._rti.dt
        self.nx = self._rti.nx
        self.np = self._rti.nu
        self.rate = float(cfg.rate)
        self.weights = ControllerWeights(self)
        self._ref_fn: ReferenceFunction | None = None
        self._t_prev: float | None = None
        self._t_plan = 0.0
        self._stats: ControllerStats | None = None
        self._traces: np.ndarray | None = None
        self._lambdas_given: np.ndarray | None = None
        self._ref_yaw = np.zeros(self.N + 1)
        self._node_offsets = self.dt * np.arange(self.N + 1)
        # Angular velocities, thrusts and inputs of a reference function's plan (transposed).
        self._ref_defaults = (
            np.zeros((3, self.N + 1)),
            np.ascontiguousarray(np.tile(self._hover, (self.N + 1, 1)).T),
            np.zeros((self.np, self.N)),
        )

    # ------------------------------------------------------------------ tunables
    def _update(self, fn: Callable[[Any], None]) -> None:
        s = self._rti.settings
        fn(s)
        self._rti.settings = s

    def _settings_read(self) -> Any:
        """The RTI settings for reading (never write into it): one copy, taken again only after a
        write (``settings_revision`` changes), not one per property read."""
        rev = self._rti.settings_revision
        if getattr(self, "_snapshot_rev", None) != rev:
            self._snapshot, self._snapshot_rev = self._rti.settings, rev
        return self._snapshot

    def set_weight(self, name: str, value: Any) -> None:
        """Set one cost weight (position, velocity, orientation, angular_velocity: 3 or 1 values;
        thrust, input, vision: scalars). Effective at the next step."""
        if name in _VECTOR_WEIGHTS:
            arr = np.broadcast_to(np.asarray(value, dtype=float), (3,)).copy()
        elif name in _SCALAR_WEIGHTS:
            arr = float(value)
        else:
            raise ValueError(f"unknown weight {name!r}; one of {_VECTOR_WEIGHTS + _SCALAR_WEIGHTS}")
        if not np.all(np.isfinite(arr)) or np.any(np.asarray(arr) < 0):
            raise ValueError(f"weight {name} must be finite and >= 0")
        if name == "input" and not arr > 0:
            raise ValueError("weight input must be > 0")

        def f(s: Any) -> None:
            w = s.weights
            setattr(w, name, arr)
            s.weights = w

        self._update(f)

    def _set_visibility(self, name: str, value: float, *, positive: bool = True) -> None:
        value = float(value)
        if not math.isfinite(value) or (positive and value <= 0):
            raise ValueError(f"{name} must be finite{' and > 0' if positive else ''}")

        def f(s: Any) -> None:
            v = s.visibility
            setattr(v, name, value)
            s.visibility = v

        self._update(f)

    @property
    def perception(self) -> bool:
        """False: the same controller without the perception terms (the baseline)."""
        return bool(self._settings_read().perception)

    @perception.setter
    def perception(self, on: bool) -> None:
        self._update(lambda s: setattr(s, "perception", bool(on)))

    @property
    def min_visible(self) -> float:
        return float(self._settings_read().n_min)

    @min_visible.setter
    def min_visible(self, n: float) -> None:
        n = float(n)
        if not math.isfinite(n) or n < 0 or n > self.max_visible_value:
            raise ValueError("min_visible must be finite, >= 0 and <= max_visible")
        self._update(lambda s: setattr(s, "n_min", n))

    @property
    def max_visible_value(self) -> float:
        return float(self._settings_read().n_max)

    @property
    def max_visible(self) -> float | None:
        n = self.max_visible_value
        return None if math.isinf(n) else n

    @max_visible.setter
    def max_visible(self, n: float | None) -> None:
        value = math.inf if n is None else float(n)
        if math.isnan(value) or value < self.min_visible:
            raise ValueError("max_visible must be >= min_visible (None: no upper bound)")
        self._update(lambda s: setattr(s, "n_max", value))

    @property
    def steepness(self) -> float:
        """nu of eq. 15."""
        return float(self._settings_read().visibility.nu)

    @steepness.setter
    def steepness(self, nu: float) -> None:
        self._set_visibility("nu", nu)

    @property
    def depth_steepness(self) -> float:
        """nu_z of the in-front factor (1/m)."""
        return float(self._settings_read().visibility.nu_z)

    @depth_steepness.setter
    def depth_steepness(self, nu_z: float) -> None:
        self._set_visibility("nu_z", nu_z)

    @property
    def min_depth(self) -> float:
        """Depth (m) where the in-front factor is 1/2."""
        return float(self._settings_read().visibility.z_min)

    @min_depth.setter
    def min_depth(self, z: float) -> None:
        self._set_visibility("z_min", z, positive=False)

    @property
    def count_model(self) -> str:
        """How "n_min <= #visible <= n_max" enters the QP: "margin" (default: one soft row per
        needed marker on its visibility margin, robust under RTI) or "sigmoid" (the paper's single
        row on the sum of sigmoids, eq. 14a/15)."""
        return (
            "sigmoid" if self._settings_read().count_model == _core.CountModel.Sigmoid else "margin"
        )

    @count_model.setter
    def count_model(self, name: str) -> None:
        models = {"margin": _core.CountModel.Margin, "sigmoid": _core.CountModel.Sigmoid}
        if name not in models:
            raise ValueError('count_model must be "margin" or "sigmoid"')
        self._update(lambda s: setattr(s, "count_model", models[name]))

    @property
    def fov_margin(self) -> float:
        """tan units: a marker counts when its tag is this far inside the image (default 0.03)."""
        return float(self._settings_read().visibility.margin)

    @fov_margin.setter
    def fov_margin(self, m: float) -> None:
        if not (math.isfinite(float(m)) and float(m) >= 0.0):
            raise ValueError("fov_margin must be finite and >= 0")
        self._set_visibility("margin", m, positive=False)

    @property
    def marker_radius(self) -> float:
        """m: radius of the tags around their centres (the FoV shrinks by radius / depth)."""
        return float(self._settings_read().visibility.marker_radius)

    @marker_radius.setter
    def marker_radius(self, r: float) -> None:
        if not (math.isfinite(float(r)) and float(r) >= 0.0):
            raise ValueError("marker_radius must be finite and >= 0")
        self._set_visibility("marker_radius", r, positive=False)

    @property
    def reach(self) -> float:
        """tan units: margin model, markers further outside the FoV get no row (fading in from
        reach / 2): an unreachable n_min degrades to keeping the markers within reach."""
        return float(self._settings_read().reach)

    @reach.setter
    def reach(self, r: float) -> None:
        r = float(r)
        if not (math.isfinite(r) and r > 0):
            raise ValueError("reach must be finite and > 0")
        self._update(lambda s: setattr(s, "reach", r))

    @property
    def swing(self) -> float:
        """Margin model: each count row holds, to first order, over +-swing * T / N around its
        node (g - swing T/N |dg/dt| >= 0, the margin's rate along the node's velocity and angular
        velocity), so that the count holds between the nodes too; 0: at the nodes only."""
        return float(self._settings_read().swing)

    @swing.setter
    def swing(self, value: float) -> None:
        v = float(value)
        if not (math.isfinite(v) and v >= 0):
            raise ValueError("swing must be finite and >= 0")
        self._update(lambda s: setattr(s, "swing", v))

    @property
    def view_rate_weight(self) -> float:
        """Extra angular-velocity weight of the perception terms (the rows are sampled at the
        nodes: without it the plan swings the camera between nodes)."""
        return float(self._settings_read().view_rate_weight)

    @view_rate_weight.setter
    def view_rate_weight(self, w: float) -> None:
        w = float(w)
        if not (math.isfinite(w) and w >= 0):
            raise ValueError("view_rate_weight must be finite and >= 0")
        self._update(lambda s: setattr(s, "view_rate_weight", w))

    @property
    def tilt_limit(self) -> tuple[float, float]:
        """(angle in degrees, weight) of the soft tilt cap of the perception terms: visibility is
        never bought with a tilt beyond the angle (weight 0: no cap)."""
        s = self._settings_read()
        return math.degrees(float(s.tilt_max)), float(s.tilt_weight)

    @tilt_limit.setter
    def tilt_limit(self, value: tuple[float, float]) -> None:
        deg, w = (float(v) for v in value)
        if not (0.0 < deg < 180.0 and math.isfinite(w) and w >= 0.0):
            raise ValueError("tilt_limit: angle in (0, 180) degrees and weight >= 0")

        def f(s: Any) -> None:
            s.tilt_max = math.radians(deg)
            s.tilt_weight = w

        self._update(f)

    @property
    def quality_decay(self) -> float:
        """mu of eq. 17 (applied to the traces given to ``set_markers``)."""
        return float(self._settings_read().mu)

    @quality_decay.setter
    def quality_decay(self, mu: float) -> None:
        mu = float(mu)
        if not math.isfinite(mu) or mu < 0:
            raise ValueError("quality_decay must be finite and >= 0")
        self._update(lambda s: setattr(s, "mu", mu))
        if self._traces is not None:
            self._apply_markers_lambdas()

    @property
    def slack_penalty(self) -> tuple[float, float]:
        """(L1, quadratic) penalties of the visible-count slack."""
        s = self._settings_read()
        return float(s.slack_l1), float(s.slack_l2)

    @slack_penalty.setter
    def slack_penalty(self, value: tuple[float, float]) -> None:
        l1, l2 = (float(v) for v in value)
        if not (math.isfinite(l1) and math.isfinite(l2) and l1 >= 0 and l2 >= 0):
            raise ValueError("slack penalties must be finite and >= 0")

        def f(s: Any) -> None:
            s.slack_l1 = l1
            s.slack_l2 = l2

        self._update(f)

    def tunables(self) -> dict[str, Any]:
        """Every live-tunable value in force, by its property name (``weights`` as a dict), read
        from one copy of the settings: the same values as the properties, for a per-step log."""
        s = self._settings_read()
        v, w = s.visibility, s.weights
        return {
            "min_visible": float(s.n_min),
            "max_visible_value": float(s.n_max),
            "steepness": float(v.nu),
            "quality_decay": float(s.mu),
            "perception": bool(s.perception),
            "count_model": "sigmoid" if s.count_model == _core.CountModel.Sigmoid else "margin",
            "fov_margin": float(v.margin),
            "marker_radius": float(v.marker_radius),
            "reach": float(s.reach),
            "depth_steepness": float(v.nu_z),
            "min_depth": float(v.z_min),
            "view_rate_weight": float(s.view_rate_weight),
            "tilt_limit": (math.degrees(float(s.tilt_max)), float(s.tilt_weight)),
            "slack_penalty": (float(s.slack_l1), float(s.slack_l2)),
            "weights": {
                **{k: np.array(getattr(w, k), dtype=float) for k in _VECTOR_WEIGHTS},
                **{k: float(getattr(w, k)) for k in _SCALAR_WEIGHTS},
            },
        }

    @property
    def prepare_threads(self) -> int:
        """Threads of the preparation phase: 1, or 2 to share the nodes' linearisation and cost
        with a helper thread (the same plan bit for bit; it pays only when a core is free)."""
        return int(self._settings_read().prepare_threads)

    @prepare_threads.setter
    def prepare_threads(self, n: int) -> None:
        if int(n) not in (1, 2):
            raise ValueError(f"prepare_threads must be 1 or 2, got {n}")
        self._update(lambda s: setattr(s, "prepare_threads", int(n)))

    @property
    def qp_settings(self) -> Any:
        """A copy of the QP solver settings (assign a modified copy back)."""
        return self._rti.settings.qp

    @qp_settings.setter
    def qp_settings(self, q: Any) -> None:
        self._update(lambda s: setattr(s, "qp", q))

    # ------------------------------------------------------------------ reference
    def node_times(self, t: float | None = None) -> np.ndarray:
        """Times of the N+1 nodes of the plan starting at t (default: the last step's time)."""
        t0 = self._t_plan if t is None else float(t)
        return t0 + self._node_offsets

    def set_reference(
        self,
        positions: np.ndarray,
        velocities: np.ndarray | None = None,
        yaw: np.ndarray | float | None = None,
        *,
        orientations: np.ndarray | None = None,
        angular_velocities: np.ndarray | None = None,
        thrusts: np.ndarray | None = None,
        inputs: np.ndarray | None = None,
    ) -> None:
        """Per-node references over the horizon (node k at t + k T / N); replaces any reference
        function. positions/velocities (N+1, 3) or (3,) for all nodes; yaw (N+1,) or scalar, rad;
        orientations (N+1, 4) [w x y z] instead of yaw; thrusts (N+1, np), default hover;
        inputs (N, np), default 0."""
        self._ref_fn = None
        self._write_reference(
            positions, velocities, yaw, orientations, angular_velocities, thrusts, inputs
        )

    def set_reference_function(self, f: ReferenceFunction | None) -> None:
        """f(t: (N+1,) array) -> (positions (N+1,3), velocities (N+1,3), yaw (N+1,) rad), called
        at every step with the node times (a ``WaypointTrajectory`` fits). None: keep the last."""
        self._ref_fn = f

    def _nodes(self, a: Any, width: int, name: str, default: np.ndarray, n: int) -> np.ndarray:
        if a is None:
            return default
        arr = np.asarray(a, dtype=float)
        if arr.ndim == 1 and arr.shape == (width,):
            arr = np.tile(arr, (n, 1))
        if arr.shape != (n, width):
            raise ValueError(
                f"{name}: expected shape ({n}, {width}) or ({width},), got {arr.shape}"
            )
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{name}: non-finite values")
        return arr

    def _write_reference(
        self, positions, velocities, yaw, orientations, angular_velocities, thrusts, inputs
    ) -> None:  # noqa: ANN001
        n = self.N + 1
        zeros3 = np.zeros((n, 3))
        P = self._nodes(positions, 3, "positions", zeros3, n)
        V = self._nodes(velocities, 3, "velocities", zeros3, n)
        if orientations is not None:
            Q = self._nodes(orientations, 4, "orientations", zeros3, n)
            norms = np.linalg.norm(Q, axis=1)
            if np.any(norms < 1e-9):
                raise ValueError("orientations: zero quaternion")
            Q = Q / norms[:, None]
        else:
            y = np.zeros(n) if yaw is None else np.broadcast_to(np.asarray(yaw, float), (n,))
            if not np.all(np.isfinite(y)):
                raise ValueError("yaw: non-finite values")
            self._ref_yaw = np.array(y)
            Q = yaw_to_quaternion(y)
        # Left out: zero angular velocities and inputs, hover thrusts (built once, transposed).
        W0, G0, U0 = self._ref_defaults
        W = (
            W0
            if angular_velocities is None
            else self._nodes(angular_velocities, 3, "angular_velocities", zeros3, n).T
        )
        G = G0 if thrusts is None else self._nodes(thrusts, self.np, "thrusts", G0.T, n).T
        U = U0 if inputs is None else self._nodes(inputs, self.np, "inputs", U0.T, self.N).T
        self._rti.set_reference(P.T, V.T, Q.T, W, G, U)

    def _apply_reference_function(self, t: float) -> None:
        f = self._ref_fn
        if f is None:
            return
        times = float(t) + self._node_offsets
        if type(f) is WaypointTrajectory:  # the loop's own reference: finite by construction
            P, V, yaw = f.controller_reference(times)
            self._ref_yaw = yaw
            W0, G0, U0 = self._ref_defaults
            self._rti.set_reference(P, V, yaw_to_quaternion(yaw).T, W0, G0, U0)
            return
        p, v, yaw = f(times)
        self._write_reference(p, v, yaw, None, None, None, None)

    # ------------------------------------------------------------------ markers
    def set_markers(
        self,
        positions: np.ndarray,
        *,
        traces: np.ndarray | None = None,
        lambdas: np.ndarray | None = None,
        normals: np.ndarray | None = None,
    ) -> None:
        """Markers known now (world positions (m, 3), at most ``max_markers``), with either the
        traces tr(P_i) of their covariance (lambda_i = exp(-quality_decay tr(P_i)), eq. 17) or the
        weights lambda_i directly (default 1). Optional unit normals (m, 3) add a facing factor."""
        P = np.asarray(positions, dtype=float).reshape(-1, 3)
        m = P.shape[0]
        if traces is not None and lambdas is not None:
            raise ValueError("give traces or lambdas, not both")
        # Method forms of the reductions: np.all/np.any cost 2 us each on these small arrays.
        if not np.isfinite(P).all():
            raise ValueError("marker positions must be finite")
        N = _NO_NORMALS if normals is None else np.asarray(normals, float).reshape(-1, 3)
        if normals is not None and N.shape[0] != m:
            raise ValueError("normals must have one row per marker")
        self._traces = None
        if traces is not None:
            tr = np.asarray(traces, dtype=float).reshape(-1)
            if tr.size != m or not np.isfinite(tr).all() or (tr < 0).any():
                raise ValueError("traces must be finite, >= 0, one per marker")
            self._traces = tr
            lam = np.exp(-self.quality_decay * tr)
        elif lambdas is not None:
            lam = np.asarray(lambdas, dtype=float).reshape(-1)
            if lam.size != m or not np.isfinite(lam).all() or (lam < 0).any():
                raise ValueError("lambdas must be finite, >= 0, one per marker")
        else:
            lam = np.ones(m)
        self._marker_positions, self._marker_normals = P, N
        self._rti.set_markers(P.T, lam, N.T)

    def _apply_markers_lambdas(self) -> None:
        assert self._traces is not None
        lam = np.exp(-self.quality_decay * self._traces)
        self._rti.set_markers(self._marker_positions.T, lam, self._marker_normals.T)

    def clear_markers(self) -> None:
        self._traces = None
        self._rti.clear_markers()

    @property
    def marker_weights(self) -> np.ndarray:
        """Current lambda_i."""
        return np.asarray(self._rti.marker_lambdas)

    # ------------------------------------------------------------------ stepping
    def _full_state(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=float).reshape(-1)
        if x.size not in (13, self.nx):
            raise ValueError(f"state must have 13 or {self.nx} entries, got {x.size}")
        first = self._t_prev is None
        if x.size == 13:  # thrusts not given: the last command (hover before the first step)
            return np.concatenate([x, self._rti.thrust_command])
        if self.thrust_state == "command" and not first:
            return np.concatenate([x[:13], self._rti.thrust_command])
        return x.copy()

    def prepare(self, t: float) -> None:
        """Preparation phase for the control instant t (before the measurement arrives)."""
        t = float(t)
        self._apply_reference_function(t)
        dt_shift = 0.0 if self._t_prev is None else max(t - self._t_prev, 0.0)
        self._rti.prepare(dt_shift)
        self._t_prev = t
        self._t_plan = t

    def feedback(self, x: np.ndarray) -> np.ndarray:
        """Feedback phase: embed the measured state, solve; returns the thrust command (np,)."""
        cmd = np.array(self._rti.feedback(self._full_state(x)))
        self._stats = None
        return cmd

    def step(self, t: float, x: np.ndarray) -> np.ndarray:
        """One control cycle at time t with the measured state x (13 + np, or 13: the thrusts are
        then the last command). Returns the thrust command (np,), always finite and in bounds."""
        xf = self._full_state(x)
        if self._t_prev is None and np.isfinite(xf).all():
            self._rti.initialize(xf)
        self.prepare(t)
        cmd = np.array(self._rti.feedback(xf))
        self._stats = None
        return cmd

    def reset(self) -> None:
        """Forget the plan: the next step starts from the state it is given."""
        self._rti.reset()
        self._t_prev = None
        self._stats = None

    # ------------------------------------------------------------------ outputs
    @property
    def thrust_command(self) -> np.ndarray:
        return np.array(self._rti.thrust_command)

    @property
    def input(self) -> np.ndarray:
        """First planned thrust rate u_0 (N/s)."""
        return np.array(self._rti.u0)

    def predicted_states(self) -> np.ndarray:
        """Plan after the last step: (N+1, 13 + np), node k at node_times()[k]."""
        return np.array(self._rti.states).T

    def predicted_inputs(self) -> np.ndarray:
        """(N, np) thrust rates of the plan."""
        return np.array(self._rti.inputs).T

    def predicted_visible(self) -> np.ndarray:
        """(N+1,) smooth visible count of the plan (node 0: at the measured state)."""
        return np.array(self._rti.visible)

    @property
    def stats(self) -> ControllerStats:
        if self._stats is None:
            s = self._rti.stats
            self._stats = ControllerStats(
                status=s.status_name,
                qp_status=s.qp_status_name,
                qp_iterations=int(s.qp_iterations),
                prepare_us=float(s.prepare_us),
                feedback_us=float(s.feedback_us),
                res_stat=float(s.res_stat),
                res_eq=float(s.res_eq),
                res_ineq=float(s.res_ineq),
                res_comp=float(s.res_comp),
                defect_max=float(s.defect_max),
                slack_max=float(s.slack_max),
                margin_slack_max=float(s.margin_slack_max),
                count_slack_max=float(
                    s.margin_slack_max if self.count_model == "margin" else s.slack_max
                ),
                visible_now=float(s.visible_now),
                visible_predicted_min=float(s.visible_predicted_min),
                fallback=bool(s.fallback),
                consecutive_failures=int(s.consecutive_failures),
                message=s.message,
            )
        return self._stats

    @property
    def core(self) -> Any:
        """The underlying ``_core.RtiController`` (advanced use)."""
        return self._rti
