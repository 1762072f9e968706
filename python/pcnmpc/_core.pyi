# Type stubs of the private C++ extension. One section per binding file (cpp/bindings/bind_*.cpp).
from typing import Any

import numpy as np
import numpy.typing as npt

Array = npt.NDArray[np.float64]

# --- platform (bind_platform.cpp) -------------------------------------------------------------

class CameraParams:
    p_BC: Array
    R_BC: Array
    fov_h: float
    width: int
    height: int
    pixel_noise: float
    rate: float
    def __init__(self) -> None: ...
    def tan_half_h(self) -> float: ...
    def tan_half_v(self) -> float: ...
    def focal_px(self) -> float: ...

class PlatformParams:
    name: str
    mass: float
    inertia: Array
    drag_coefficient: float
    positions: Array
    directions: Array
    spins: Array
    thrust_min: float
    thrust_max: float
    rate_min: float
    rate_max: float
    gravity: float
    camera: CameraParams
    def __init__(self) -> None: ...

class PlatformCheck:
    @property
    def ok(self) -> bool: ...
    @property
    def message(self) -> str: ...
    @property
    def rank(self) -> int: ...

class PlatformData:
    def __init__(self, model: Platform) -> None: ...

class Platform:
    def __init__(self, params: PlatformParams) -> None: ...
    @property
    def params(self) -> PlatformParams: ...
    @property
    def num_propellers(self) -> int: ...
    @property
    def nx(self) -> int: ...
    @property
    def nu(self) -> int: ...
    @property
    def Gf(self) -> Array: ...
    @property
    def Gt(self) -> Array: ...
    def dynamics(self, x: Array, u: Array) -> tuple[Array, Array, Array]: ...
    def rk4(
        self, data: PlatformData, x: Array, u: Array, dt: float
    ) -> tuple[Array, Array, Array]: ...
    def hover_thrusts(self) -> Array: ...
    def check(self) -> PlatformCheck: ...

# --- controller: perception terms and RTI N-MPC (bind_controller.cpp) ---------------------------

class VisibilitySettings:
    nu: float
    nu_z: float
    z_min: float
    abs_eps: float
    depth_floor: float
    nu_facing: float
    cos_facing: float
    def __init__(self) -> None: ...

class CameraGeometry:
    H: float
    V: float
    R_BC: Array
    p_BC: Array
    def __init__(self, cam: CameraParams | None = ...) -> None: ...

class MarkerSet:
    def __init__(self, capacity: int = 16) -> None: ...
    @property
    def capacity(self) -> int: ...
    @property
    def size(self) -> int: ...
    def set(self, positions: Array, lambdas: Array = ..., normals: Array = ...) -> None: ...
    def clear(self) -> None: ...
    def set_lambdas_from_traces(self, traces: Array, mu: float) -> None: ...
    @property
    def positions(self) -> Array: ...
    @property
    def lambdas(self) -> Array: ...

def sigmoid(x: float) -> float: ...
def visibility(
    camera: CameraGeometry, settings: VisibilitySettings, c: Array
) -> tuple[float, Array]: ...
def visibility_facing(
    camera: CameraGeometry, settings: VisibilitySettings, c: Array, n_c: Array
) -> tuple[float, Array, Array]: ...
def camera_point(
    camera: CameraGeometry, R_WB: Array, p_WB: Array, p_marker: Array
) -> tuple[Array, Array]: ...
def bearing_residual(c: Array, weight: float) -> tuple[Array, Array]: ...
def visible_count(
    camera: CameraGeometry,
    settings: VisibilitySettings,
    markers: MarkerSet,
    R_WB: Array,
    p_WB: Array,
) -> tuple[float, Array]: ...
def bearing_residuals(
    camera: CameraGeometry, markers: MarkerSet, w: float, R_WB: Array, p_WB: Array
) -> tuple[Array, Array]: ...

class RtiStatus:
    Success: RtiStatus
    QpFailure: RtiStatus
    NonFinite: RtiStatus
    InvalidInput: RtiStatus

class RtiWeights:
    position: Array
    velocity: Array
    orientation: Array
    angular_velocity: Array
    thrust: float
    input: float
    vision: float
    def __init__(self) -> None: ...

class RtiSettings:
    N: int
    T: float
    max_markers: int
    dt_command: float
    perception: bool
    n_min: float
    n_max: float
    mu: float
    visibility: VisibilitySettings
    slack_l1: float
    slack_l2: float
    replan_defect: float
    step_penalty_position: float
    step_penalty_attitude: float
    weights: RtiWeights
    qp: Any  # QpSettings (bind_qp.cpp)
    def __init__(self) -> None: ...

class RtiStats:
    status: RtiStatus
    status_name: str
    qp_status: Any
    qp_status_name: str
    qp_iterations: int
    prepare_us: float
    feedback_us: float
    res_stat: float
    res_eq: float
    res_ineq: float
    res_comp: float
    defect_max: float
    slack_max: float
    visible_now: float
    visible_predicted_min: float
    fallback: bool
    consecutive_failures: int
    replans: int
    message: str

class RtiController:
    N: int
    dt: float
    nx: int
    ndx: int
    nu: int
    settings: RtiSettings
    def __init__(self, model: Platform, settings: RtiSettings = ...) -> None: ...
    @property
    def camera(self) -> CameraGeometry: ...
    def set_weights(self, w: RtiWeights) -> None: ...
    def set_visibility(self, v: VisibilitySettings) -> None: ...
    def set_markers(self, positions: Array, lambdas: Array = ..., normals: Array = ...) -> None: ...
    def clear_markers(self) -> None: ...
    @property
    def num_markers(self) -> int: ...
    @property
    def marker_lambdas(self) -> Array: ...
    @property
    def marker_positions(self) -> Array: ...
    @property
    def marker_normals(self) -> Array: ...
    def set_reference(
        self,
        position: Array,
        velocity: Array,
        orientation: Array,
        angular_velocity: Array,
        thrust: Array,
        input: Array,
    ) -> None: ...
    @property
    def reference(self) -> dict[str, Array]: ...
    def reset(self) -> None: ...
    def initialize(self, x0: Array) -> None: ...
    def prepare(self, dt_shift: float) -> None: ...
    def feedback(self, x0: Array) -> Array: ...
    @property
    def stats(self) -> RtiStats: ...
    @property
    def states(self) -> Array: ...
    @property
    def inputs(self) -> Array: ...
    @property
    def u0(self) -> Array: ...
    @property
    def thrust_command(self) -> Array: ...
    @property
    def visible(self) -> Array: ...
    def retract(self, x: Array, dx: Array) -> Array: ...
    def difference(self, y: Array, x: Array) -> Array: ...
    def linearize_dynamics(
        self, x: Array, u: Array, x_next_bar: Array
    ) -> tuple[Array, Array, Array]: ...
    def qp_stage(self, k: int) -> dict[str, Array]: ...

# --- end controller ------------------------------------------------------------------------------

def __getattr__(name: str) -> Any: ...
