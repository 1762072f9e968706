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

def __getattr__(name: str) -> Any: ...
