"""SE(3) transforms, camera intrinsics and look-at poses.

Conventions used everywhere in acevis:

* Poses are 4x4 homogeneous matrices named ``T_a_b``: they map points expressed in frame ``b``
  into frame ``a`` (``p_a = T_a_b @ p_b``). ``T_world_cam`` is the camera pose in the world.
* Cameras follow the OpenCV convention: +x right, +y down, +z forward (the optical axis).
* Lengths are metres, angles radians, images ``(H, W)`` row-major.
* Functions accept a single pose ``(4, 4)`` or a batch ``(..., 4, 4)`` where stated.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = ArrayLike
"""Anything ``np.asarray`` turns into floats: an array, a list or tuple of numbers, a number."""


def make_pose(rotation: FloatArray, translation: FloatArray) -> NDArray[np.float64]:
    """Build ``(..., 4, 4)`` poses from rotations ``(..., 3, 3)`` and translations ``(..., 3)``."""
    rotation = np.asarray(rotation, dtype=np.float64)
    translation = np.asarray(translation, dtype=np.float64)
    batch = np.broadcast_shapes(rotation.shape[:-2], translation.shape[:-1])
    T = np.zeros(batch + (4, 4))
    T[..., :3, :3] = rotation
    T[..., :3, 3] = translation
    T[..., 3, 3] = 1.0
    return T


def translation_pose(translation: FloatArray) -> NDArray[np.float64]:
    """A pure translation ``(4, 4)``."""
    return make_pose(np.eye(3), translation)


def invert(T: FloatArray) -> NDArray[np.float64]:
    """Inverse of rigid transforms ``(..., 4, 4)`` (uses R^T, exact for rotations)."""
    T = np.asarray(T, dtype=np.float64)
    R = T[..., :3, :3]
    t = T[..., :3, 3]
    Rt = np.swapaxes(R, -1, -2)
    return make_pose(Rt, -np.einsum("...ij,...j->...i", Rt, t))


def transform_points(T_a_b: FloatArray, points_b: FloatArray) -> NDArray[np.float64]:
    """Map points ``(..., N, 3)`` in frame b to frame a with ``T_a_b`` ``(..., 4, 4)``."""
    T_a_b = np.asarray(T_a_b, dtype=np.float64)
    points_b = np.asarray(points_b, dtype=np.float64)
    return points_b @ np.swapaxes(T_a_b[..., :3, :3], -1, -2) + T_a_b[..., None, :3, 3]


def rotation_angle(R_a: FloatArray, R_b: FloatArray) -> NDArray[np.float64]:
    """Geodesic angle (radians) between rotations ``(..., 3, 3)``."""
    R = np.swapaxes(np.asarray(R_a, float), -1, -2) @ np.asarray(R_b, float)
    cos = (np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.arccos(np.clip(cos, -1.0, 1.0))


def rotation_about_axis(axis: FloatArray, angle: FloatArray) -> NDArray[np.float64]:
    """Rodrigues: rotations ``(..., 3, 3)`` by ``angle`` ``(...)`` about unit ``axis`` ``(..., 3)``."""
    axis = np.asarray(axis, dtype=np.float64)
    axis = axis / np.linalg.norm(axis, axis=-1, keepdims=True)
    angle = np.asarray(angle, dtype=np.float64)
    x, y, z = axis[..., 0], axis[..., 1], axis[..., 2]
    zero = np.zeros_like(x)
    K = np.stack([zero, -z, y, z, zero, -x, -y, x, zero], axis=-1).reshape(axis.shape[:-1] + (3, 3))
    s = np.sin(angle)[..., None, None]
    c = np.cos(angle)[..., None, None]
    return np.eye(3) + s * K + (1 - c) * (K @ K)


def look_at(
    eye: FloatArray,
    target: FloatArray,
    up: FloatArray = (0.0, 0.0, 1.0),
    roll: FloatArray = 0.0,
) -> NDArray[np.float64]:
    """Camera poses ``T_world_cam`` ``(..., 4, 4)`` (OpenCV axes) at ``eye`` looking at ``target``.

    The optical axis (+z) points from ``eye`` to ``target``; image "up" (-y) is as close to
    ``up`` as possible, then the camera is rolled by ``roll`` radians about its optical axis
    (a look-at view's roll is free, which inverse kinematics exploits). When the view is
    parallel to ``up`` the world x axis is used as image right.
    """
    eye = np.asarray(eye, dtype=np.float64)
    target = np.asarray(target, dtype=np.float64)
    up = np.asarray(up, dtype=np.float64)
    z = target - eye
    norm = np.linalg.norm(z, axis=-1, keepdims=True)
    if np.any(norm < 1e-9):
        raise ValueError("look_at: eye and target coincide")
    z = z / norm
    x = np.cross(z, np.broadcast_to(up, z.shape))  # image right = forward x up ... then flip y
    x_norm = np.linalg.norm(x, axis=-1, keepdims=True)
    fallback = np.broadcast_to(np.array([1.0, 0.0, 0.0]), z.shape)
    degenerate = x_norm < 1e-6
    x = np.where(degenerate, fallback - np.sum(fallback * z, -1, keepdims=True) * z, x)
    x = x / np.linalg.norm(x, axis=-1, keepdims=True)
    y = np.cross(z, x)
    R = np.stack([x, y, z], axis=-1)
    roll = np.asarray(roll, dtype=np.float64)
    if np.any(roll != 0):
        R = R @ rotation_about_axis(np.broadcast_to([0.0, 0.0, 1.0], roll.shape + (3,)), roll)
    return make_pose(R, eye)


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics of a ``width x height`` image (pixels; principal point in pixels)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @staticmethod
    def from_fov(width: int, height: int, fov_y_deg: float) -> CameraIntrinsics:
        """Square pixels, centred principal point, vertical field of view ``fov_y_deg``."""
        fy = 0.5 * height / np.tan(np.deg2rad(fov_y_deg) / 2.0)
        return CameraIntrinsics(width, height, float(fy), float(fy), (width - 1) / 2.0, (height - 1) / 2.0)

    @property
    def K(self) -> NDArray[np.float64]:
        """The 3x3 camera matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def fov_y(self) -> float:
        """Vertical field of view in radians."""
        return float(2.0 * np.arctan(0.5 * self.height / self.fy))

    def scaled(self, width: int, height: int) -> CameraIntrinsics:
        """The same camera at another resolution (e.g. low-res imagined depth maps)."""
        sx, sy = width / self.width, height / self.height
        return CameraIntrinsics(
            width, height, self.fx * sx, self.fy * sy, (self.cx + 0.5) * sx - 0.5, (self.cy + 0.5) * sy - 0.5
        )

    def to_dict(self) -> dict[str, float]:
        return {"width": self.width, "height": self.height, "fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy}

    @staticmethod
    def from_dict(d: dict[str, float]) -> CameraIntrinsics:
        return CameraIntrinsics(int(d["width"]), int(d["height"]), float(d["fx"]), float(d["fy"]), float(d["cx"]), float(d["cy"]))

    def pixel_rays(self) -> NDArray[np.float64]:
        """Unnormalised ray directions ``(H, W, 3)`` in the camera frame with z = 1."""
        u, v = np.meshgrid(np.arange(self.width), np.arange(self.height))
        return np.stack([(u - self.cx) / self.fx, (v - self.cy) / self.fy, np.ones_like(u, dtype=float)], -1)


def depth_to_points(depth: FloatArray, intrinsics: CameraIntrinsics, T_world_cam: FloatArray | None = None,
                    stride: int = 1) -> NDArray[np.float64]:
    """Back-project valid pixels (depth > 0) of ``depth`` ``(H, W)`` metres to ``(N, 3)`` points.

    Points are in the camera frame, or in the world when ``T_world_cam`` is given.
    """
    depth = np.asarray(depth)[::stride, ::stride]
    rays = intrinsics.pixel_rays()[::stride, ::stride]
    valid = np.isfinite(depth) & (depth > 0)
    pts = rays[valid] * depth[valid][:, None]
    if T_world_cam is not None:
        pts = transform_points(T_world_cam, pts)
    return pts


@dataclass(frozen=True)
class Bbox:
    """Axis-aligned box in the world frame: ``lower`` and ``upper`` corners ``(3,)`` metres."""

    lower: tuple[float, float, float]
    upper: tuple[float, float, float]

    def __post_init__(self) -> None:
        lo, hi = np.asarray(self.lower, float), np.asarray(self.upper, float)
        if lo.shape != (3,) or hi.shape != (3,) or not np.all(np.isfinite(lo)) or not np.all(np.isfinite(hi)):
            raise ValueError(f"Bbox needs two finite 3-vectors, got lower={self.lower} upper={self.upper}")
        if np.any(hi <= lo):
            raise ValueError(f"Bbox upper corner must exceed lower on every axis: lower={self.lower} upper={self.upper}")

    @staticmethod
    def from_arrays(lower: FloatArray, upper: FloatArray) -> Bbox:
        lo = tuple(float(v) for v in np.asarray(lower).reshape(3))
        hi = tuple(float(v) for v in np.asarray(upper).reshape(3))
        return Bbox(lo, hi)  # type: ignore[arg-type]

    @staticmethod
    def parse(text: str) -> Bbox:
        """Parse ``"x0,y0,z0,x1,y1,z1"`` (metres, world frame); ValueError says what is wrong (the
        caller names where the text came from: a command-line option, a file's metadata)."""
        try:
            vals = [float(v) for v in text.replace(" ", "").split(",")]
        except ValueError as e:
            raise ValueError(f"a bbox is six comma-separated numbers x0,y0,z0,x1,y1,z1, got {text!r}") from e
        if len(vals) != 6:
            raise ValueError(f"a bbox is six numbers x0,y0,z0,x1,y1,z1, got {len(vals)} in {text!r}")
        return Bbox.from_arrays(vals[:3], vals[3:])

    @property
    def lo(self) -> NDArray[np.float64]:
        return np.asarray(self.lower, dtype=np.float64)

    @property
    def hi(self) -> NDArray[np.float64]:
        return np.asarray(self.upper, dtype=np.float64)

    @property
    def center(self) -> NDArray[np.float64]:
        return 0.5 * (self.lo + self.hi)

    @property
    def size(self) -> NDArray[np.float64]:
        return self.hi - self.lo

    def contains(self, points: FloatArray) -> NDArray[np.bool_]:
        """Which of ``points`` ``(..., 3)`` lie inside (inclusive)."""
        p = np.asarray(points)
        return np.all((p >= self.lo) & (p <= self.hi), axis=-1)

    def corners(self) -> NDArray[np.float64]:
        """The 8 corners ``(8, 3)``."""
        idx = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)])
        return np.where(idx == 0, self.lo, self.hi)

    def to_list(self) -> list[float]:
        return [*self.lower, *self.upper]


def task_frame_for_bbox(bbox: Bbox, size: float = 0.30, below: float = 0.05) -> NDArray[np.float64]:
    """``T_world_task`` of the TSDF cube for a target ``bbox`` (Breyer et al.).

    The task frame is axis-aligned with the world; its origin (the cube's lower corner) sits at
    the bbox centre in x and y minus ``size / 2`` and ``below`` metres under the bbox bottom.
    """
    c = bbox.center
    origin = np.array([c[0] - size / 2.0, c[1] - size / 2.0, bbox.lo[2] - below])
    return translation_pose(origin)


def vertex_normals(vertices: NDArray[np.floating], faces: NDArray[np.integer]) -> NDArray[np.float32]:
    """Area-weighted unit vertex normals (V, 3) float32 of a triangle mesh: vertices (V, 3), faces
    (F, 3) indices (the simulator's render bodies and the recordings' meshes use this one)."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    n = np.zeros_like(v)
    for k in range(3):
        np.add.at(n, f[:, k], fn)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    return n.astype(np.float32)
