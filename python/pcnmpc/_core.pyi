# Type stubs of the private C++ extension. One section per binding file (cpp/bindings/bind_*.cpp).
from typing import Any, overload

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
    def rk4_tangent(
        self, data: PlatformData, x: Array, u: Array, dt: float
    ) -> tuple[Array, Array, Array]: ...
    def _rk4_generic(
        self, data: PlatformData, x: Array, u: Array, dt: float
    ) -> tuple[Array, Array, Array]: ...
    def hover_thrusts(self) -> Array: ...
    def check(self) -> PlatformCheck: ...

# --- qp (bind_qp.cpp) ---------------------------------------------------------------------------

IntArray = npt.NDArray[np.int32]

class QpStatus:
    Solved: QpStatus
    MaxIterations: QpStatus
    Infeasible: QpStatus
    NumericalError: QpStatus
    InvalidInput: QpStatus
    name: str
    value: int
    def __init__(self, value: int) -> None: ...
    def __int__(self) -> int: ...

def _qp_kernels(force_generic: bool = False) -> str: ...

# Testing hooks of the dense kernels (ocp_qp_kernels.hpp) on unpadded arrays: the kernels the
# solver picks for a node of that shape (nu given, nx = nx1 = n - nu for syrk/trmm/potrf).
def _qpk_syrk_add(
    M: Array,
    U: Array,
    generic: bool = False,
    nu: int = -1,
    lo: npt.ArrayLike | None = None,
    hi: npt.ArrayLike | None = None,
) -> Array: ...
def _qpk_syrk_potrf(
    M: Array,
    U: Array,
    generic: bool = False,
    nu: int = -1,
    lo: npt.ArrayLike | None = None,
    hi: npt.ArrayLike | None = None,
    dg: Array | None = None,
    from_h: bool = False,
) -> tuple[bool, Array]: ...
def _qpk_row_block_extents(X: Array) -> Array: ...
def _qpk_trmm(
    X: Array, L: Array, generic: bool = False, nu: int = -1, ext: npt.ArrayLike | None = None
) -> Array: ...
def _qpk_transpose(
    A: Array, copy: bool = False, generic: bool = False, nu: int = -1
) -> tuple[Array, float]: ...
def _qpk_copy_tril(M: Array, generic: bool = False, nu: int = -1) -> Array: ...
def _qpk_gemv(
    A: Array, x: Array, y: Array, trans: bool = False, generic: bool = False, nu: int = -1
) -> Array: ...
def _qpk_potrf(M: Array, generic: bool = False, nu: int = -1) -> tuple[bool, Array]: ...
def _qpk_stat(
    R: Array,
    S: Array,
    Q: Array,
    BAt: Array,
    z: Array,
    pi: Array,
    pim: Array | None = None,
    g: Array | None = None,
    generic: bool = False,
    zero_s: bool = False,
) -> Array: ...
def _qpk_dyn(BAt: Array, z: Array, b: Array, xn: Array, generic: bool = False) -> Array: ...
def _qpk_back(
    L: Array,
    h: Array,
    nu: int,
    Lp: Array,
    req: Array,
    p1: Array,
    BAt: Array,
    generic: bool = False,
    product: bool = False,
) -> Array: ...
def _qpk_fwd(
    L: Array,
    h: Array,
    dz: Array,
    nu: int,
    Lp: Array,
    req: Array,
    p1: Array,
    BAt: Array,
    generic: bool = False,
    duals: bool = True,
) -> tuple[Array, Array, Array]: ...

# The element-wise kernels of the iteration (ocp_qp_kernels.hpp, VectorKernels) on 1-D arrays.
def _qpk_step(t: Array, dt: Array, l: Array, dl: Array, generic: bool = False) -> float: ...
def _qpk_update_ineq(
    a: float, dl: Array, dt: Array, mask: Array, l: Array, t: Array, generic: bool = False
) -> tuple[Array, Array, Array, Array, Array, tuple[float, float, float]]: ...
def _qpk_duals(
    Lp: Array, dxn: Array, p1: Array, nu: int, nx: int, generic: bool = False
) -> Array: ...
def _qpk_comp_after(
    a: float, dl: Array, dt: Array, mask: Array, l: Array, t: Array, generic: bool = False
) -> float: ...
def _qpk_ineq_state(
    l: Array, t: Array, generic: bool = False
) -> tuple[Array, Array, Array, tuple[float, float, float]]: ...
def _qpk_scaled_comp(
    s: float, rc: Array, l: Array, r: Array, tinv: Array, generic: bool = False
) -> Array: ...
def _qpk_mu_after(
    a: float, l: Array, t: Array, dl: Array, dt: Array, generic: bool = False
) -> float: ...
def _qpk_corrector(
    target: float, dl: Array, dt: Array, mask: Array, rc: Array, generic: bool = False
) -> Array: ...
def _qpk_axpy_scan(
    a: float, d: Array, x: Array, generic: bool = False
) -> tuple[Array, float, float, float]: ...

class OcpQpDims:
    N: int
    nx: list[int]
    nu: list[int]
    nbx: list[int]
    nbu: list[int]
    ng: list[int]
    ns: list[int]
    def __init__(
        self,
        N: int = 0,
        nx: list[int] = ...,
        nu: list[int] = ...,
        nbx: list[int] = ...,
        nbu: list[int] = ...,
        ng: list[int] = ...,
        ns: list[int] = ...,
    ) -> None: ...
    def validate(self) -> None: ...

class OcpQp:
    def __init__(self, dims: OcpQpDims) -> None: ...
    @property
    def dims(self) -> OcpQpDims: ...
    A: list[Array]  # per-node numpy views (writable in place)
    B: list[Array]  # per-node numpy views (writable in place)
    b: list[Array]  # per-node numpy views (writable in place)
    Q: list[Array]  # per-node numpy views (writable in place)
    S: list[Array]  # per-node numpy views (writable in place)
    R: list[Array]  # per-node numpy views (writable in place)
    q: list[Array]  # per-node numpy views (writable in place)
    r: list[Array]  # per-node numpy views (writable in place)
    idxbx: list[IntArray]  # per-node numpy views (writable in place)
    idxbu: list[IntArray]  # per-node numpy views (writable in place)
    lbx: list[Array]  # per-node numpy views (writable in place)
    ubx: list[Array]  # per-node numpy views (writable in place)
    lbu: list[Array]  # per-node numpy views (writable in place)
    ubu: list[Array]  # per-node numpy views (writable in place)
    C: list[Array]  # per-node numpy views (writable in place)
    D: list[Array]  # per-node numpy views (writable in place)
    lg: list[Array]  # per-node numpy views (writable in place)
    ug: list[Array]  # per-node numpy views (writable in place)
    idxs: list[IntArray]  # per-node numpy views (writable in place)
    Zl: list[Array]  # per-node numpy views (writable in place)
    Zu: list[Array]  # per-node numpy views (writable in place)
    zl: list[Array]  # per-node numpy views (writable in place)
    zu: list[Array]  # per-node numpy views (writable in place)
    def set_A(self, k: int, value: npt.ArrayLike) -> None: ...
    def set_B(self, k: int, value: npt.ArrayLike) -> None: ...
    def set_b(self, k: int, value: npt.ArrayLike) -> None: ...
    def set_Q(self, k: int, value: npt.ArrayLike) -> None: ...
    def set_S(self, k: int, value: npt.ArrayLike) -> None: ...
    def set_R(self, k: int, value: npt.ArrayLike) -> None: ...
    def set_q(self, k: int, value: npt.ArrayLike) -> None: ...
    def set_r(self, k: int, value: npt.ArrayLike) -> None: ...
    def set_idxbx(self, k: int, value: npt.ArrayLike) -> None: ...
    def set_idxbu(self, k: int, value: npt.ArrayLike) -> None: ...
    def set_lbx(self, k: int, value: npt.ArrayLike) -> None: ...
    def set_ubx(self, k: int, value: npt.ArrayLike) -> None: ...
    def set_lbu(self, k: int, value: npt.ArrayLike) -> None: ...
    def set_ubu(self, k: int, value: npt.ArrayLike) -> None: ...
    def set_C(self, k: int, value: npt.ArrayLike) -> None: ...
    def set_D(self, k: int, value: npt.ArrayLike) -> None: ...
    def set_lg(self, k: int, value: npt.ArrayLike) -> None: ...
    def set_ug(self, k: int, value: npt.ArrayLike) -> None: ...
    def set_idxs(self, k: int, value: npt.ArrayLike) -> None: ...
    def set_Zl(self, k: int, value: npt.ArrayLike) -> None: ...
    def set_Zu(self, k: int, value: npt.ArrayLike) -> None: ...
    def set_zl(self, k: int, value: npt.ArrayLike) -> None: ...
    def set_zu(self, k: int, value: npt.ArrayLike) -> None: ...

class OcpQpSolution:
    objective: float
    def __init__(self, dims: OcpQpDims) -> None: ...
    x: list[Array]  # per-node numpy views (writable in place)
    u: list[Array]  # per-node numpy views (writable in place)
    pi: list[Array]  # per-node numpy views (writable in place)
    lam_lbx: list[Array]  # per-node numpy views (writable in place)
    lam_ubx: list[Array]  # per-node numpy views (writable in place)
    lam_lbu: list[Array]  # per-node numpy views (writable in place)
    lam_ubu: list[Array]  # per-node numpy views (writable in place)
    lam_lg: list[Array]  # per-node numpy views (writable in place)
    lam_ug: list[Array]  # per-node numpy views (writable in place)
    sl: list[Array]  # per-node numpy views (writable in place)
    su: list[Array]  # per-node numpy views (writable in place)
    lam_ls: list[Array]  # per-node numpy views (writable in place)
    lam_us: list[Array]  # per-node numpy views (writable in place)
    def set_x(self, k: int, value: npt.ArrayLike) -> None: ...
    def set_u(self, k: int, value: npt.ArrayLike) -> None: ...
    def set_pi(self, k: int, value: npt.ArrayLike) -> None: ...
    def set_lam_lbx(self, k: int, value: npt.ArrayLike) -> None: ...
    def set_lam_ubx(self, k: int, value: npt.ArrayLike) -> None: ...
    def set_lam_lbu(self, k: int, value: npt.ArrayLike) -> None: ...
    def set_lam_ubu(self, k: int, value: npt.ArrayLike) -> None: ...
    def set_lam_lg(self, k: int, value: npt.ArrayLike) -> None: ...
    def set_lam_ug(self, k: int, value: npt.ArrayLike) -> None: ...
    def set_sl(self, k: int, value: npt.ArrayLike) -> None: ...
    def set_su(self, k: int, value: npt.ArrayLike) -> None: ...
    def set_lam_ls(self, k: int, value: npt.ArrayLike) -> None: ...
    def set_lam_us(self, k: int, value: npt.ArrayLike) -> None: ...

class QpSettings:
    max_iter: int
    tol_stat: float
    tol_eq: float
    tol_ineq: float
    tol_comp: float
    reg: float
    warm_start: bool
    mu0: float
    mu0_min: float
    mehrotra_start: bool
    warm_duals: bool
    warm_floor: float
    warm_adapt: float
    warm_floor_min: float
    warm_mu: float
    warm_restart_alpha: float
    tau: float
    infeas_tol: float
    infeas_dual: float
    gondzio_max: int
    itref_max: int
    itref_mu: float
    check_input: bool
    estimate_residuals: bool
    trial_step: bool
    exploit_structure: bool
    def __init__(self) -> None: ...

class QpStats:
    @property
    def status(self) -> QpStatus: ...
    @property
    def iterations(self) -> int: ...
    @property
    def res_stat(self) -> float: ...
    @property
    def res_eq(self) -> float: ...
    @property
    def res_ineq(self) -> float: ...
    @property
    def res_comp(self) -> float: ...
    @property
    def solve_time_us(self) -> float: ...
    @property
    def mu(self) -> float: ...
    @property
    def alpha(self) -> float: ...
    @property
    def refinements(self) -> int: ...
    @property
    def correctors(self) -> int: ...
    @property
    def restarts(self) -> int: ...
    @property
    def structured_nodes(self) -> int: ...
    @property
    def trials(self) -> int: ...
    @property
    def trials_kept(self) -> int: ...
    @property
    def affine_steps(self) -> int: ...
    def __init__(self) -> None: ...

class OcpQpSolver:
    settings: QpSettings
    def __init__(self, dims: OcpQpDims, settings: QpSettings = ...) -> None: ...
    def solve(self, qp: OcpQp, sol: OcpQpSolution) -> QpStatus: ...
    @property
    def stats(self) -> QpStats: ...
    @property
    def dims(self) -> OcpQpDims: ...
    def _solve_repeat(self, qp: OcpQp, sol: OcpQpSolution, n: int) -> QpStatus: ...

# --- end qp --------------------------------------------------------------------------------------

# --- camera (bind_camera.cpp) -----------------------------------------------------------------

class CameraStatus:
    ok: CameraStatus
    behind_camera: CameraStatus
    degenerate: CameraStatus
    invalid_input: CameraStatus
    @property
    def name(self) -> str: ...
    @property
    def value(self) -> int: ...

class Intrinsics:
    def __init__(self) -> None: ...
    @staticmethod
    def from_params(params: CameraParams) -> Intrinsics: ...
    @property
    def f(self) -> float: ...
    @property
    def cx(self) -> float: ...
    @property
    def cy(self) -> float: ...
    @property
    def width(self) -> int: ...
    @property
    def height(self) -> int: ...

def marker_corners(size: float) -> Array: ...
def refine_tag_corners(
    image: npt.NDArray[np.uint8], corners: Array, max_shift_px: float = 1.5
) -> tuple[Array, int]: ...

class MarkerMeasurement:
    @property
    def status(self) -> CameraStatus: ...
    @property
    def p_BM(self) -> Array: ...
    @property
    def q_BM(self) -> Array: ...
    @property
    def cov_B(self) -> Array: ...
    @property
    def cov_C(self) -> Array: ...
    @property
    def min_eigenvalue_information(self) -> float: ...

class CameraModel:
    def __init__(self, params: CameraParams, min_depth: float = 1e-3) -> None: ...
    @property
    def params(self) -> CameraParams: ...
    @property
    def intrinsics(self) -> Intrinsics: ...
    @property
    def min_depth(self) -> float: ...
    def project(self, X_C: Array) -> tuple[Array, Array] | None: ...
    def project_marker(
        self, size: float, p_CM: Array, R_CM: Array
    ) -> tuple[CameraStatus, Array, Array]: ...
    def pose_covariance(
        self, size: float, sigma_c: float, p_CM: Array, R_CM: Array
    ) -> tuple[CameraStatus, Array]: ...
    def refine_pose(
        self, size: float, corners: Array, p_CM: Array, R_CM: Array, max_iterations: int = 20
    ) -> tuple[CameraStatus, Array, Array, float, int]: ...
    def reprojection_rms(self, size: float, corners: Array, p_CM: Array, R_CM: Array) -> float: ...
    def pose_to_body(self, p_CM: Array, R_CM: Array) -> tuple[Array, Array]: ...
    def covariance_to_body(self, cov_C: Array) -> tuple[Array, Array]: ...
    def measure(
        self, size: float, p_CM: Array, R_CM: Array, sigma_c: float = -1.0
    ) -> MarkerMeasurement: ...
    def measure_batch(
        self, size: float, p_CM: Array, q_CM: Array, sigma_c: float = -1.0
    ) -> list[MarkerMeasurement]: ...

# --- end camera --------------------------------------------------------------------------------

# --- ippe (bind_ippe.cpp) ---------------------------------------------------------------------

def ippe_square(
    intrinsics: Intrinsics, size: float, corners: Array
) -> tuple[CameraStatus, tuple[Array, Array, float], tuple[Array, Array, float]]: ...
def ippe_square_batch(
    intrinsics: Intrinsics, size: float, corners: Array
) -> tuple[npt.NDArray[np.int32], Array, Array, Array]: ...

# --- pose estimator (bind_pose_estimator.cpp) -------------------------------------------------

class PoseReject:
    none: PoseReject
    border: PoseReject
    small: PoseReject
    behind: PoseReject
    oblique: PoseReject
    reprojection: PoseReject
    degenerate: PoseReject
    @property
    def name(self) -> str: ...
    @property
    def value(self) -> int: ...

class PoseEstimatorSettings:
    border_px: float
    min_side_px: float
    cos_max_view: float
    max_reprojection_px: float
    inflate_ambiguous: bool
    tilt_floor: bool
    refine: bool
    def __init__(self) -> None: ...

class PoseEstimator:
    def __init__(
        self, params: CameraParams, size: float, settings: PoseEstimatorSettings
    ) -> None: ...
    @property
    def size(self) -> float: ...
    @property
    def settings(self) -> PoseEstimatorSettings: ...
    def tilt_variance(self, side_over_sigma: float, cos_view: float) -> float: ...
    def lobe_variance(self, a: float, phi: float) -> float: ...
    def estimate_frame(
        self,
        corners: Array,
        sigma_c: Array,
        has_pred: npt.NDArray[np.bool_],
        p_pred: Array,
        q_pred: Array,
        S_pred: Array,
    ) -> tuple[
        npt.NDArray[np.int32],
        npt.NDArray[np.bool_],
        Array,
        Array,
        Array,
        Array,
        npt.NDArray[np.bool_],
        Array,
        Array,
        Array,
        Array,
        Array,
        Array,
    ]: ...

# --- geometric camera (bind_geometric_camera.cpp) ---------------------------------------------

class VisibilityGates:
    border_px: float
    min_side_px: float
    cos_max: float
    @overload
    def __init__(self) -> None: ...
    @overload
    def __init__(self, border_px: float, min_side_px: float, cos_max: float) -> None: ...

def visible_marker_corners(
    camera: CameraModel,
    size: float,
    gates: VisibilityGates,
    p_WB: Array,
    R_WB: Array,
    p_WM: Array,
    R_WM: Array,
) -> tuple[npt.NDArray[np.int32], Array]: ...

# --- controller: perception terms and RTI N-MPC (bind_controller.cpp) ---------------------------

class VisibilitySettings:
    nu: float
    margin: float
    marker_radius: float
    margin_sharpness: float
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
def visibility_margin(
    camera: CameraGeometry, settings: VisibilitySettings, c: Array
) -> tuple[float, Array]: ...
def visibility_margin_facing(
    camera: CameraGeometry, settings: VisibilitySettings, c: Array, n_c: Array
) -> tuple[float, Array, Array]: ...
def marker_margin(
    camera: CameraGeometry,
    settings: VisibilitySettings,
    markers: MarkerSet,
    i: int,
    R_WB: Array,
    p_WB: Array,
) -> tuple[float, Array]: ...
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

class CountModel:
    Margin: CountModel
    Sigmoid: CountModel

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
    prepare_threads: int
    warm_start_duals: bool
    warm_start_duals_off: bool
    count_model: CountModel
    count_rows: int
    reach: float
    swing: float
    view_rate_weight: float
    terminal_accel_weight: float
    tilt_max: float
    tilt_weight: float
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
    prepare_helper_nodes: int
    feedback_us: float
    res_stat: float
    res_eq: float
    res_ineq: float
    res_comp: float
    defect_max: float
    slack_max: float
    margin_slack_max: float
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
    @property
    def settings_revision(self) -> int: ...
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
    _reference_prepare: bool
    def qp_stage(self, k: int) -> dict[str, Array]: ...
    def qp_copy(self) -> OcpQp: ...
    def qp_solution_stage(self, k: int) -> dict[str, Array]: ...

# --- end controller ------------------------------------------------------------------------------

# --- eskf (bind_eskf.cpp) -----------------------------------------------------------------------

class EskfStatus:
    Accepted: EskfStatus
    Initialized: EskfStatus
    RejectedGate: EskfStatus
    RejectedNonFinite: EskfStatus
    RejectedInvalid: EskfStatus
    Stale: EskfStatus
    IgnoredCapacity: EskfStatus
    Pending: EskfStatus
    NotInitialized: EskfStatus
    @property
    def name(self) -> str: ...
    @property
    def value(self) -> int: ...

class EskfSettings:
    angular_acceleration_noise: float
    jerk_noise: float
    marker_process_noise_position: float
    marker_process_noise_rotation: float
    marker_aging_noise: float
    marker_visibility_grace: float
    marker_confirmations: int
    marker_confirmation_window: float
    gyro_noise: float
    accel_noise: float
    gravity: float
    gate_gyro: float
    gate_accel: float
    imu_lockout_samples: int
    gate_marker: float
    gate_marker_position: float
    marker_recovery_rejections: int
    marker_hypothesis_resolved: float
    variance_floor: float
    max_dt: float
    initial_position_sigma: float
    initial_attitude_sigma: float
    initial_velocity_sigma: float
    initial_angular_velocity_sigma: float
    initial_acceleration_sigma: float
    defer_marker_blocks: bool
    defer_max_correction: float
    def __init__(self) -> None: ...
    def validate(self) -> None: ...

class MarkerAlternative:
    p_B: Array
    q_B_wxyz: Array
    cov: Array
    cov_chosen: Array
    weight: float
    corner_weight: float
    def __init__(self) -> None: ...

class EskfStats:
    predictions: int
    gyro_accepted: int
    gyro_rejected: int
    accel_accepted: int
    accel_rejected: int
    gyro_recoveries: int
    accel_recoveries: int
    marker_accepted: int
    marker_rejected: int
    markers_initialized: int
    markers_ignored: int
    markers_unconfirmed: int
    markers_ambiguous: int
    markers_resolved: int
    markers_flipped: int
    markers_reinitialized: int
    marker_position_only: int
    candidates_restarted: int
    imu_updates_deferred: int
    imu_updates_direct: int
    nonfinite: int
    invalid: int
    stale: int
    not_initialized: int
    last_nis_gyro: float
    last_nis_accel: float
    last_nis_marker: float
    last_predict_us: float
    total_predict_us: float
    last_update_us: float
    total_update_us: float

class Eskf:
    settings: EskfSettings
    def __init__(self, capacity: int, settings: EskfSettings = ...) -> None: ...
    def reset(self, t: float, p: Array, q_wxyz: Array, v: Array, w: Array) -> None: ...
    def predict(self, t: float) -> EskfStatus: ...
    def update_gyro(self, t: float, w_meas: Array) -> EskfStatus: ...
    def update_accel(self, t: float, f_meas: Array) -> EskfStatus: ...
    def update_marker(
        self,
        t: float,
        id: int,
        p_B: Array,
        q_B_wxyz: Array,
        cov: Array,
        alt: MarkerAlternative | None = None,
    ) -> EskfStatus: ...
    def predict_marker(self, id: int) -> tuple[Array, Array, Array, bool] | None: ...
    def marker_ambiguous(self, slot: int) -> bool: ...
    def process_imu(self, t: float, gyro: Array, accel: Array) -> tuple[EskfStatus, EskfStatus]: ...
    def process_imu_batch(self, t: Array, gyro: Array, accel: Array) -> npt.NDArray[np.int32]: ...
    @property
    def stats(self) -> EskfStats: ...
    def reset_stats(self) -> None: ...
    @property
    def initialized(self) -> bool: ...
    @property
    def time(self) -> float: ...
    @property
    def capacity(self) -> int: ...
    @property
    def num_markers(self) -> int: ...
    @property
    def dim(self) -> int: ...
    def controller_state(self) -> Array: ...
    def acceleration(self) -> Array: ...
    def covariance_body(self) -> Array: ...
    def covariance(self) -> Array: ...
    def process_noise(self, dt: float) -> Array: ...
    def marker_ids(self) -> npt.NDArray[np.int32]: ...
    def marker_positions(self) -> Array: ...
    def marker_quaternions(self) -> Array: ...
    def marker_covariances(self) -> Array: ...
    def marker_traces(self) -> Array: ...
    def marker_last_seen(self) -> Array: ...
    def slot_of(self, id: int) -> int: ...
    def predict_markers(self) -> tuple[Array, Array, Array, Array]: ...
    def snapshot(self) -> tuple[Array, Array, Array, Array, Array, Array]: ...

def eskf_propagate(
    p: Array, q_wxyz: Array, v: Array, w: Array, a: Array, dt: float
) -> tuple[Array, Array]: ...
def eskf_accel_model(q_wxyz: Array, a: Array, gravity: float = 9.81) -> tuple[Array, Array]: ...
def eskf_marker_model(
    p: Array, q_wxyz: Array, p_i: Array, q_i_wxyz: Array
) -> tuple[Array, Array, Array]: ...

# --- end eskf ---------------------------------------------------------------------------------

def __getattr__(name: str) -> Any: ...

# --- reference (bind_reference.cpp) -----------------------------------------------------------

def hermite_sample(
    knot_t: Array, knot_y: Array, knot_v: Array, t: Array
) -> tuple[Array, Array, Array]: ...

class ControlCycle:
    """One control cycle of the default closed loop in one call: the filter's estimate and map
    (eq. 17 weights) to the controller, the waypoint reference at the nodes, prepare, feedback and
    the cycle's log row into a buffer of ``capacity`` rows allocated once."""

    def __init__(
        self,
        eskf: Eskf,
        rti: RtiController,
        knot_t: Array,
        knot_y: Array,
        knot_v: Array,
        hover_thrust: Array,
        marker_ids: Array,
        margin_count: bool,
        capacity: int,
    ) -> None: ...
    def run(self, t: float, x_true: Array, detected: Array) -> Array: ...
    @property
    def rows(self) -> int: ...
    @property
    def capacity(self) -> int: ...
    @property
    def last_time(self) -> float: ...
    @property
    def columns(self) -> list[tuple[str, int, int, tuple[int, ...], str]]: ...
    def log(self) -> Array: ...

class FrameFusion:
    """One camera frame into the filter in one call: the filter's predictions of the frame's tags,
    the shared pose path and the marker updates (mapped markers first); per-tag workspaces for
    ``capacity`` tags allocated once."""

    def __init__(self, capacity: int) -> None: ...
    @property
    def capacity(self) -> int: ...
    def run(
        self,
        t: float,
        filter: Eskf,
        estimator: PoseEstimator,
        ids: npt.NDArray[np.int32],
        corners: Array,
        sigma_c: Array,
    ) -> tuple[int, npt.NDArray[np.int32], npt.NDArray[np.bool_], npt.NDArray[np.int32]]: ...
    def estimates(self, n: int) -> tuple[Array, ...]: ...

# --- physics stepper (bind_mujoco_stepper.cpp) ------------------------------------------------

class MujocoStepper:
    """MuJoCo steps, the IMU sampled at its rate with noise drawn ahead by the caller, and the
    samples into the filter, through MuJoCo's C API (``World`` uses it when it can)."""

    def __init__(
        self,
        library: str,
        model: int,
        data: int,
        gyro_adr: int,
        accel_adr: int,
        imu_period: float,
        imu_noise: bool,
        gyro_noise: float,
        accel_noise: float,
        thrust_min: float,
        thrust_max: float,
        capacity: int = 1024,
    ) -> None: ...
    def reset(self) -> None: ...
    def clear_noise(self) -> None: ...
    def set_command(self, cmd: Array) -> None: ...
    @property
    def command(self) -> Array: ...
    @property
    def samples(self) -> int: ...
    @property
    def noise_needed(self) -> int: ...
    def step(self, cmd: Array | None, n: int, filter: Eskf | None = None) -> tuple[int, int]: ...
    def add_noise(self, z: Array) -> None: ...
    def feed(self, filter: Eskf) -> bool: ...
    def pop(self) -> tuple[Array, Array, Array]: ...

# --- the default closed loop (bind_loop_runner.cpp) --------------------------------------------

class LoopEvent:
    done: LoopEvent
    crashed: LoopEvent
    warning: LoopEvent
    imu_noise: LoopEvent
    camera_noise: LoopEvent
    mapped: LoopEvent
    frame: LoopEvent
    @property
    def name(self) -> str: ...
    def __int__(self) -> int: ...

class CrashReason:
    none: CrashReason
    ground: CrashReason
    envelope: CrashReason
    flipped: CrashReason
    diverged: CrashReason
    @property
    def name(self) -> str: ...
    def __int__(self) -> int: ...

class LoopRunner:
    """The default closed loop's events in C++: the crash check and the control cycle every
    ``ctrl_every`` steps, the physics batches, the geometric camera's frames into the filter;
    back to Python for noise to draw, first mappings, warnings, crashes and the end."""

    def __init__(
        self,
        stepper: MujocoStepper,
        filter: Eskf,
        cycle: ControlCycle,
        fusion: FrameFusion | None,
        pose: PoseEstimator | None,
        camera: CameraModel | None,
        *,
        ctrl_every: int,
        timestep: float,
        cam_period: float,
        max_distance: float,
        max_tilt_deg: float,
        max_estimate_error: float,
        ground_geom: int,
        vehicle_body: int,
        pixel_noise: float,
        sigma_c: float,
        marker_size: float,
        gates: VisibilityGates,
        p_WM: Array,
        R_WM: Array,
        ids: npt.NDArray[np.int32],
        mask_slot: npt.NDArray[np.int32],
        dropouts: list[tuple[float, float]],
        frames_hint: int,
        slots: int,
    ) -> None: ...
    def start(self, steps: int, next_cam: float, mapped: int, cpp_frames: bool) -> None: ...
    @property
    def frames_in_cpp(self) -> bool: ...
    def advance(self, target: int) -> LoopEvent: ...
    @property
    def steps(self) -> int: ...
    @property
    def next_cam(self) -> float: ...
    def set_mapped(self, mapped: int) -> None: ...
    @property
    def crash_reason(self) -> CrashReason: ...
    @property
    def warning(self) -> int: ...
    @property
    def camera_noise_needed(self) -> int: ...
    def add_camera_noise(self, z: Array) -> None: ...
    def take_camera_noise(self) -> Array: ...
    def take_logs(self) -> tuple[Array, Array]: ...
    def take_counters(self) -> dict[str, Any]: ...
    def last_frame(
        self,
    ) -> (
        tuple[float, bool, npt.NDArray[np.int32], Array, npt.NDArray[np.int32], float, float] | None
    ): ...
    @property
    def detected(self) -> npt.NDArray[np.bool_]: ...
    @detected.setter
    def detected(self, mask: npt.NDArray[np.bool_]) -> None: ...
