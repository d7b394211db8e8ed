"""Software cameras of the visualization operator S: the parameter set Ω of Table 1.

A :class:`Rig` fixes everything that decides *where* each pixel's ray goes:

- Ω1, ``pixel_ratio``: output pixels per voxel edge (1 in the paper; above and below 1 allowed);
- Ω2, ``n_cameras``: number of software cameras (1, 2, or more);
- Ω3, ``beta``: the stereo angle β in degrees (|β| ≤ 180°; an observer's ≤
  :data:`torchstereo.limits.MAX_BETA`).
  Camera c of Ω2 ≥ 2 sits at
  θ_c = β/2 − c·β/(Ω2 − 1), so the left camera (c = 0) is rotated by +β/2 and the right one
  (c = Ω2 − 1) by −β/2, with the others evenly spread between them;
- Ω4, ``axis``: the rotation axis through the cube centre, in world (x, y, z) order, default
  y = (0, 1, 0);
- ``projection``: orthographic rays (Eq. 13) or perspective rays (Eq. 12).

Geometry (docs/design.md, Geometry conventions). The volume ``(D, H, W)`` = ``(z, y, x)`` is a
cube of unit voxels centred on the origin. A camera looks along −z of its own frame; a
camera-frame point q maps to the world point R(θ)·q, with R the right-handed rotation by θ
about the axis (Rodrigues' formula; about y it is
R_y(θ) = [[cos θ, 0, sin θ], [0, 1, 0], [−sin θ, 0, cos θ]]). Pixel (row j, column i) of the
H′ × W′ image, H′ = round(Ω1·H) and W′ = round(Ω1·W), has camera-plane coordinates

    u = (i + 0.5 − W′/2) / Ω1,    v = (j + 0.5 − H′/2) / Ω1,

which is ``((i + 0.5)/Ω1 − W/2, (j + 0.5)/Ω1 − H/2)`` whenever Ω1·W and Ω1·H are
integers (always at Ω1 = 1), and keeps the image centred on the cube when they are not.

Orthographic ray (Eq. 13): direction w = (0, 0, −1) in the camera frame, through the point
(u, v, 0) of the image plane, which contains the cube centre.

Perspective ray (Eq. 12): from the eye at (0, 0, ``distance``) in the camera frame, direction
w = (u_n, v_n, −1)/sqrt(u_n² + v_n² + 1) with normalised image coordinates
(u_n, v_n) = (u, v)·tan(fov/2)/(W/2), ``fov`` the full horizontal field of view. By default
``distance`` = 4 × the longest cube edge and ``fov`` = 2·atan((W/2)/distance), so the rays pass
through (u, v, 0): one pixel still spans 1/Ω1 voxels in the plane through the cube centre, and a
point at camera depth z appears magnified by distance/(distance − z).

Example:
    >>> rig = Rig(n_cameras=2, beta=30.0, size=32)
    >>> rig.angles.tolist(), rig.image_shape
    ([15.0, -15.0], (32, 32))
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import Tensor

# One parser of integers and volume sizes for every stage (renderer.py imports as_int here).
from torchstereo._validate import as_int, as_size

PROJECTIONS = ("orthographic", "perspective")

#: Default eye distance of perspective cameras, in units of the longest cube edge.
DEFAULT_DISTANCE_FACTOR = 4.0

# Direction components smaller than this are rounding residue of the rotation: a ray that moves
# less than 1e-12 voxel across a 1000-voxel cube is parallel to that axis.
_DIRECTION_EPS = 1e-15


def cos_sin_degrees(theta: float) -> tuple[float, float]:
    """cos θ and sin θ for θ in degrees, exact at multiples of 90° (a quarter turn permutes)."""
    if float(theta) % 90.0 == 0.0:
        quarter = int(round(float(theta) / 90.0)) % 4
        return ((1.0, 0.0), (0.0, 1.0), (-1.0, 0.0), (0.0, -1.0))[quarter]
    rad = math.radians(theta)
    return math.cos(rad), math.sin(rad)


def rotation_matrix(axis: Sequence[float], theta: float) -> Tensor:
    """Right-handed rotation by ``theta`` degrees about the unit vector ``axis`` (x, y, z).

    Rodrigues: R = cos θ·I + sin θ·[k]ₓ + (1 − cos θ)·k kᵀ; float64 ``(3, 3)``.
    """
    k = torch.as_tensor(axis, dtype=torch.float64)
    c, s = cos_sin_degrees(theta)
    cross = torch.tensor(
        [[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]], dtype=torch.float64
    )
    eye = torch.eye(3, dtype=torch.float64)
    return c * eye + s * cross + (1.0 - c) * torch.outer(k, k)


class Rig:
    """The cameras of S (Ω1–Ω4 of Table 1) for volumes of one shape.

    Args:
        n_cameras: Ω2, number of cameras, ≥ 1. One camera sits at θ = 0 (``beta`` must be 0).
        beta: Ω3, stereo angle β in degrees (finite); cameras span +β/2 … −β/2.
        axis: Ω4, rotation axis (x, y, z) through the cube centre; normalised here. The zero
            vector (the paper's Eq. 28 writes Ω4 = [0, 0, 0]) is accepted only with β = 0.
        projection: ``"orthographic"`` (Eq. 13) or ``"perspective"`` (Eq. 12).
        pixel_ratio: Ω1 > 0, output pixels per voxel edge.
        size: volume shape, an int (cube) or ``(D, H, W)``.
        distance: perspective only: eye distance from the cube centre in voxels, larger than
            half the cube diagonal (the eye stays outside the cube for every rotation).
        fov: perspective only: full horizontal field of view in degrees, in (0, 180).
    """

    def __init__(
        self,
        *,
        n_cameras: int = 2,
        beta: float = 0.0,
        axis: Sequence[float] = (0, 1, 0),
        projection: str = "orthographic",
        pixel_ratio: float = 1.0,
        size: int | Sequence[int] = 32,
        distance: float | None = None,
        fov: float | None = None,
    ) -> None:
        if as_int(n_cameras) is None or as_int(n_cameras) < 1:
            raise ValueError(f"n_cameras must be an int >= 1, got {n_cameras!r}")
        n_cameras = as_int(n_cameras)
        try:
            beta = float(beta)
        except (TypeError, ValueError):
            raise ValueError(f"beta must be a finite angle in degrees, got {beta!r}") from None
        if not (math.isfinite(beta) and abs(beta) <= 180.0):
            raise ValueError(
                f"beta must be an angle in degrees in [-180, 180] (cameras at ±β/2, at most a "
                f"half-turn apart), got {beta!r}"
            )
        if n_cameras == 1 and beta != 0.0:
            raise ValueError(
                f"beta must be 0 with n_cameras=1 (a single camera sits at θ = 0), got {beta!r}"
            )
        try:
            axis_t = torch.as_tensor([float(a) for a in axis], dtype=torch.float64)
        except (TypeError, ValueError):
            raise ValueError(f"axis must be 3 finite numbers (x, y, z), got {axis!r}") from None
        if axis_t.shape != (3,) or not bool(torch.isfinite(axis_t).all()):
            raise ValueError(f"axis must be 3 finite numbers (x, y, z), got {axis!r}")
        norm = float(torch.linalg.vector_norm(axis_t))
        if norm == 0.0:
            if beta != 0.0:
                raise ValueError(f"axis must be a non-zero vector when beta != 0, got {axis!r}")
            axis_t = torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64)
        else:
            axis_t = axis_t / norm
        if projection not in PROJECTIONS:
            raise ValueError(f"projection must be one of {PROJECTIONS}, got {projection!r}")
        try:
            pixel_ratio = float(pixel_ratio)
        except (TypeError, ValueError):
            raise ValueError(
                f"pixel_ratio must be a finite number > 0, got {pixel_ratio!r}"
            ) from None
        if not (math.isfinite(pixel_ratio) and pixel_ratio > 0.0):
            raise ValueError(f"pixel_ratio must be a finite number > 0, got {pixel_ratio!r}")
        shape = as_size(size)
        image = (round(pixel_ratio * shape[1]), round(pixel_ratio * shape[2]))
        if min(image) < 1:
            raise ValueError(
                f"pixel_ratio={pixel_ratio} gives an empty image {image} for size {shape}"
            )

        self.n_cameras = n_cameras
        self.beta = beta
        self.axis = tuple(float(a) for a in axis_t)
        self.projection = projection
        self.pixel_ratio = pixel_ratio
        self.volume_shape: tuple[int, int, int] = shape
        self.image_shape: tuple[int, int] = image
        self.distance: float | None = None
        self.fov: float | None = None
        if projection == "perspective":
            half_diagonal = 0.5 * math.sqrt(sum(d * d for d in shape))
            if distance is None:
                distance = DEFAULT_DISTANCE_FACTOR * max(shape)
            try:
                distance = float(distance)
            except (TypeError, ValueError):
                raise ValueError(f"distance must be a finite number, got {distance!r}") from None
            if not (math.isfinite(distance) and distance > half_diagonal):
                raise ValueError(
                    f"distance must be finite and > half the cube diagonal ({half_diagonal:.3f} "
                    f"voxels) so the eye is outside the cube, got {distance!r}"
                )
            if fov is None:
                fov = math.degrees(2.0 * math.atan(0.5 * shape[2] / distance))
            try:
                fov = float(fov)
            except (TypeError, ValueError):
                raise ValueError(f"fov must be in (0, 180) degrees, got {fov!r}") from None
            if not (math.isfinite(fov) and 0.0 < fov < 180.0):
                raise ValueError(f"fov must be in (0, 180) degrees, got {fov!r}")
            self.distance, self.fov = distance, fov
        elif distance is not None or fov is not None:
            raise ValueError(
                "distance and fov apply only to projection='perspective'; "
                f"got distance={distance!r}, fov={fov!r} with projection={projection!r}"
            )

    def __repr__(self) -> str:
        extra = ""
        if self.projection == "perspective":
            extra = f", distance={self.distance:g}, fov={self.fov:g}"
        return (
            f"Rig(n_cameras={self.n_cameras}, beta={self.beta:g}, axis={self.axis}, "
            f"projection={self.projection!r}, pixel_ratio={self.pixel_ratio:g}, "
            f"size={self.volume_shape}{extra})"
        )

    @property
    def angles(self) -> Tensor:
        """Camera rotation angles θ_c in degrees, float64 ``(n_cameras,)``: +β/2 … −β/2."""
        if self.n_cameras == 1:
            return torch.zeros(1, dtype=torch.float64)
        c = torch.arange(self.n_cameras, dtype=torch.float64)
        return self.beta / 2.0 - c * (self.beta / (self.n_cameras - 1))

    @property
    def rotations(self) -> Tensor:
        """Camera-to-world rotations R(θ_c), float64 ``(n_cameras, 3, 3)`` in (x, y, z)."""
        return torch.stack([rotation_matrix(self.axis, float(t)) for t in self.angles])

    @property
    def rows_separable(self) -> bool:
        """True when every image row sees one volume y-row: orthographic rays and rotations
        that leave y alone (axis ±y, or β = 0), so S splits into independent (z, x) planes."""
        if self.projection != "orthographic":
            return False
        e_y = torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64)
        rot = self.rotations
        return bool((rot[:, :, 1] == e_y).all() and (rot[:, 1, :] == e_y).all())

    def pixel_coordinates(self) -> tuple[Tensor, Tensor]:
        """Camera-plane coordinates (u, v) of the pixel centres, float64 ``(H′, W′)`` each."""
        hp, wp = self.image_shape
        u = (torch.arange(wp, dtype=torch.float64) + 0.5 - wp / 2.0) / self.pixel_ratio
        v = (torch.arange(hp, dtype=torch.float64) + 0.5 - hp / 2.0) / self.pixel_ratio
        return u.expand(hp, wp), v[:, None].expand(hp, wp)

    def camera_directions(self) -> Tensor:
        """Ray directions w_{u,v} in the camera frame, float64 ``(H′, W′, 3)``, unit length.

        Orthographic: Eq. (13), w = (0, 0, −1). Perspective: Eq. (12),
        w = (u_n, v_n, −1)/sqrt(u_n² + v_n² + 1), (u_n, v_n) = (u, v)·tan(fov/2)/(W/2).
        """
        u, v = self.pixel_coordinates()
        if self.projection == "orthographic":
            w = torch.zeros(*u.shape, 3, dtype=torch.float64)
            w[..., 2] = -1.0
            return w
        scale = math.tan(math.radians(self.fov) / 2.0) / (self.volume_shape[2] / 2.0)
        un, vn = u * scale, v * scale
        norm = torch.sqrt(un * un + vn * vn + 1.0)
        return torch.stack([un / norm, vn / norm, -1.0 / norm], dim=-1)

    def camera_origins(self) -> Tensor:
        """Ray origins in the camera frame, float64 ``(H′, W′, 3)``: (u, v, 0) on the image
        plane (orthographic) or the eye (0, 0, distance) (perspective)."""
        u, v = self.pixel_coordinates()
        if self.projection == "orthographic":
            return torch.stack([u, v, torch.zeros_like(u)], dim=-1)
        eye = torch.tensor([0.0, 0.0, self.distance], dtype=torch.float64)
        return eye.expand(*u.shape, 3).clone()

    def rays(self) -> tuple[Tensor, Tensor]:
        """World-frame ray origins and unit directions, float64 ``(n_cameras, H′, W′, 3)`` each.

        The point at parameter t is ``origin + t·direction``; t grows from the camera into the
        scene (front to back).
        """
        rot = self.rotations
        origins = torch.einsum("cab,hwb->chwa", rot, self.camera_origins())
        directions = torch.einsum("cab,hwb->chwa", rot, self.camera_directions())
        directions = torch.where(
            directions.abs() < _DIRECTION_EPS, torch.zeros_like(directions), directions
        )
        return origins, directions

    def camera_depth_points(self, depths: Tensor) -> Tensor:
        """Camera-frame points where each pixel's ray reaches camera depth z, for each z in
        ``depths`` (``(K,)``): float64 ``(K, H′, W′, 3)``.

        Used by ``slice`` and ``volume`` rendering: depth z_k = k + 0.5 − D/2 is the plane of
        slice k at β = 0.
        """
        depths = torch.as_tensor(depths, dtype=torch.float64).reshape(-1)
        origins = self.camera_origins()
        dirs = self.camera_directions()
        # Camera-frame z along the ray: z = o_z + t·w_z, with w_z < 0 for both projections.
        t = (depths[:, None, None] - origins[None, ..., 2]) / dirs[None, ..., 2]
        return origins[None] + t[..., None] * dirs[None]

    def depth_points(self, depths: Tensor) -> Tensor:
        """World-frame :meth:`camera_depth_points`: float64 ``(n_cameras, K, H′, W′, 3)``."""
        return torch.einsum("cab,khwb->ckhwa", self.rotations, self.camera_depth_points(depths))
