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
    gate_marker: float
    variance_floor: float
    max_dt: float
    initial_position_sigma: float
    initial_attitude_sigma: float
    initial_velocity_sigma: float
    initial_angular_velocity_sigma: float
    initial_acceleration_sigma: float
    def __init__(self) -> None: ...
    def validate(self) -> None: ...

class EskfStats:
    predictions: int
    gyro_accepted: int
    gyro_rejected: int
    accel_accepted: int
    accel_rejected: int
    marker_accepted: int
    marker_rejected: int
    markers_initialized: int
    markers_ignored: int
    markers_pending: int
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
        self, t: float, id: int, p_B: Array, q_B_wxyz: Array, cov: Array
    ) -> EskfStatus: ...
    def process_imu(self, t: float, gyro: Array, accel: Array) -> tuple[EskfStatus, EskfStatus]: ...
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

def eskf_propagate(
    p: Array, q_wxyz: Array, v: Array, w: Array, a: Array, dt: float
) -> tuple[Array, Array]: ...
def eskf_accel_model(q_wxyz: Array, a: Array, gravity: float = 9.81) -> tuple[Array, Array]: ...
def eskf_marker_model(
    p: Array, q_wxyz: Array, p_i: Array, q_i_wxyz: Array
) -> tuple[Array, Array, Array]: ...

# --- end eskf ---------------------------------------------------------------------------------

def __getattr__(name: str) -> Any: ...
