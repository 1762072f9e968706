"""Marker scenes: tag36h11 markers as textured thin boxes in MuJoCo, without image files.

:func:`mjcf_fragments` gives the ``<asset>`` and ``<worldbody>`` XML the world generator splices
into its MJCF; each marker gets a flat placeholder texture ``tag_<id>`` of ``10 p x 10 p`` texels,
and after compilation :func:`apply_textures` writes the tag pixels into ``model.tex_data`` (before
any renderer is created: the renderer uploads textures when it is built).

Geometry: a box of half sizes ``(S/2, S/2, thickness/2)``, ``S`` the full tag side (10/8 of the
black square), whose +z face is the printed face, parallel to the marker frame's xy plane and
``lift`` (1 mm) in front of it so that it never z-fights with the ground it lies on (the box
extends behind it). Markers are visual only (``contype = conaffinity = 0``). Tested with
MuJoCo 4.0.x: texel row 0 maps to the face's +y edge and column 0 to its -x edge, so the image of
:func:`pcnmpc.sim.tags.tag_image` appears upright with the marker frame's x right and y up.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..rotations import matrix_to_quat, rpy_deg_to_matrix
from . import tags

TEXTURE_PREFIX = "tag_"
GEOM_PREFIX = "marker_"


@dataclass(frozen=True)
class MarkerSpec:
    """One marker of a scene (formats.md ``markers.items[]``).

    Attributes:
        id: tag36h11 id in ``[0, 586]``.
        position: tag centre in the world, m, shape (3,).
        rpy_deg: orientation of the marker frame in the world, ``Rz Ry Rx`` in degrees;
            ``[0, 0, 0]`` lies on the ground facing up.
    """

    id: int
    position: tuple[float, float, float]
    rpy_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    _R: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        tags._check_id(self.id)
        pos = tuple(float(v) for v in np.asarray(self.position, dtype=float).reshape(-1))
        rpy = tuple(float(v) for v in np.asarray(self.rpy_deg, dtype=float).reshape(-1))
        if len(pos) != 3 or not all(math.isfinite(v) for v in pos):
            raise ValueError(
                f"marker {self.id}: position must be 3 finite numbers, got {self.position}"
            )
        if len(rpy) != 3 or not all(math.isfinite(v) for v in rpy):
            raise ValueError(
                f"marker {self.id}: rpy_deg must be 3 finite numbers, got {self.rpy_deg}"
            )
        object.__setattr__(self, "id", int(self.id))
        object.__setattr__(self, "position", pos)
        object.__setattr__(self, "rpy_deg", rpy)
        R = rpy_deg_to_matrix(rpy)
        R.setflags(write=False)
        object.__setattr__(self, "_R", R)

    @property
    def p_WM(self) -> np.ndarray:
        """Tag centre in the world, shape (3,)."""
        return np.array(self.position)

    @property
    def R_WM(self) -> np.ndarray:
        """Rotation of the marker frame in the world, 3x3."""
        return self._R.copy()

    @property
    def q_WM(self) -> np.ndarray:
        """Quaternion ``[w, x, y, z]`` of the marker frame in the world."""
        return matrix_to_quat(self._R)

    def corners_world(self, size: float) -> np.ndarray:
        """The 4 corners in the world, shape (4, 3), in the detector's order."""
        return self.p_WM + tags.corners_marker_frame(size) @ self._R.T


def check_markers(markers: Iterable[MarkerSpec]) -> list[MarkerSpec]:
    """The markers as a list; ValueError on duplicate ids or non-MarkerSpec items."""
    out = list(markers)
    seen: set[int] = set()
    for m in out:
        if not isinstance(m, MarkerSpec):
            raise ValueError(f"expected MarkerSpec, got {type(m).__name__}")
        if m.id in seen:
            raise ValueError(f"duplicate marker id {m.id}")
        seen.add(m.id)
    return out


def _fmt(values: Iterable[float]) -> str:
    return " ".join(f"{v:.9g}" for v in values)


def mjcf_fragments(
    markers: Iterable[MarkerSpec],
    size: float,
    *,
    pixels_per_cell: int = 16,
    thickness: float = 0.002,
    emission: float = 0.3,
    lift: float = 0.001,
) -> tuple[str, str]:
    """MJCF for a marker scene: ``(asset_xml, worldbody_xml)`` to splice into a model.

    Args:
        markers: the scene's markers (unique ids).
        size: side of the black square, m (> 0).
        pixels_per_cell: texels per tag cell; 16 keeps edges sharp down to ~0.3 m at 640 px.
        thickness: box thickness behind the printed face, m (> 0).
        emission: material emission in [0, 1]; keeps tags readable under weak lighting.
        lift: the printed face stands this far (m, >= 0) in front of the marker's nominal plane,
            so that a tag lying on the ground or on a wall never z-fights with it (like paper
            lying on the floor). Rendered poses are then off by ``lift`` along the normal.

    Returns:
        ``asset_xml`` (textures and materials) and ``worldbody_xml`` (one visual-only box per
        marker). Call :func:`apply_textures` on the compiled model.
    """
    markers = check_markers(markers)
    if not (math.isfinite(size) and size > 0.0):
        raise ValueError(f"marker size must be positive, got {size}")
    if not (math.isfinite(thickness) and thickness > 0.0):
        raise ValueError(f"marker thickness must be positive, got {thickness}")
    if int(pixels_per_cell) < 1:
        raise ValueError(f"pixels_per_cell must be >= 1, got {pixels_per_cell}")
    if not (math.isfinite(lift) and 0.0 <= lift < 0.1):
        raise ValueError(f"marker lift must be in [0, 0.1) m, got {lift}")
    if not 0.0 <= emission <= 1.0:
        raise ValueError(f"emission must be in [0, 1], got {emission}")
    n = tags.CELLS * int(pixels_per_cell)
    half = 0.5 * tags.full_side(size)
    assets, bodies = [], []
    for m in markers:
        name = f"{TEXTURE_PREFIX}{m.id}"
        assets.append(
            f'<texture name="{name}" type="2d" builtin="flat" width="{n}" height="{n}" '
            f'rgb1="1 1 1"/>'
        )
        assets.append(
            f'<material name="{name}" texture="{name}" rgba="1 1 1 1" specular="0" '
            f'shininess="0" reflectance="0" emission="{emission:.9g}"/>'
        )
        R = m.R_WM
        centre = m.p_WM + (lift - 0.5 * thickness) * R[:, 2]  # printed face lift in front
        bodies.append(
            f'<geom name="{GEOM_PREFIX}{m.id}" type="box" '
            f'size="{_fmt((half, half, 0.5 * thickness))}" '
            f'pos="{_fmt(centre)}" quat="{_fmt(m.q_WM)}" material="{name}" '
            f'contype="0" conaffinity="0" group="1"/>'
        )
    return "\n".join(assets), "\n".join(bodies)


def visual_xml(width: int, height: int) -> str:
    """The ``<visual>`` element rendering needs: no shadows, no anti-aliasing, a large buffer."""
    return (
        f'<visual><quality shadowsize="0" offsamples="0"/>'
        f'<global offwidth="{int(width)}" offheight="{int(height)}"/></visual>'
    )


_TEXTURE_NAME = re.compile(rf"^{TEXTURE_PREFIX}(\d+)$")


def apply_textures(model: Any) -> list[int]:
    """Write the tag pixels into every texture named ``tag_<id>`` of a compiled MjModel.

    Call before creating a ``mujoco.Renderer`` (or re-upload with ``mujoco.mjr_uploadTexture``).
    Idempotent. Returns the ids written.

    Raises:
        ValueError: a ``tag_<id>`` texture is not 2D, not square, or not a multiple of 10 texels.
    """
    import mujoco  # local: the pure-geometry parts of the package do not need MuJoCo

    done = []
    for t in range(model.ntex):
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_TEXTURE, t) or ""
        match = _TEXTURE_NAME.match(name)
        if match is None:
            continue
        w, h, c = int(model.tex_width[t]), int(model.tex_height[t]), int(model.tex_nchannel[t])
        if int(model.tex_type[t]) != int(mujoco.mjtTexture.mjTEXTURE_2D):
            raise ValueError(f"texture {name}: must be type='2d'")
        if w != h or w % tags.CELLS != 0:
            raise ValueError(f"texture {name}: {w}x{h} is not square with a multiple of 10 texels")
        img = tags.tag_image(int(match.group(1)), pixels_per_cell=w // tags.CELLS)
        texels = np.repeat(img[:, :, None], c, axis=2)
        if c == 4:
            texels[:, :, 3] = 255
        adr = int(model.tex_adr[t])
        model.tex_data[adr : adr + w * h * c] = texels.reshape(-1)
        done.append(int(match.group(1)))
    return done
