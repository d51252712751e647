"""Parallel-jaw grasps and their orientation parametrisation.

Grasp frame (as VGN/GIGA): origin at the grasp centre (midway between the fingertips),
+z the approach direction (from the hand towards the object), +y the axis the fingers close
along, +x = y cross z. The Panda gripper is symmetric under a half-turn about +z, so a grasp
with in-plane angle ``a`` equals the one with ``a + pi``.

The orientation is split (GraspNet style) into a *view* ``v`` (the unit approach direction,
world or task frame) and an *in-plane angle* ``a`` about it, measured from a reference x axis
that depends on ``v`` only (see :func:`reference_axes`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from acevis.core.geometry import make_pose

W_MAX = 0.08
"""Maximum opening width of the Panda gripper (metres)."""


def reference_axes(view: NDArray[np.floating]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Reference in-plane axes ``(x0, y0)`` ``(..., 3)`` for unit approach directions ``view``.

    ``y0 = normalize(view x e)`` and ``x0 = y0 x view`` with ``e`` = +x, or +y when the view
    is within ~25 deg of +-x; the map is smooth over the top-down and side views grasps use.
    """
    v = np.asarray(view, dtype=np.float64)
    v = v / np.linalg.norm(v, axis=-1, keepdims=True)
    ex = np.broadcast_to([1.0, 0.0, 0.0], v.shape)
    ey = np.broadcast_to([0.0, 1.0, 0.0], v.shape)
    near_x = np.abs(v[..., 0:1]) > 0.9
    e = np.where(near_x, ey, ex)
    y0 = np.cross(v, e)
    y0 = y0 / np.linalg.norm(y0, axis=-1, keepdims=True)
    x0 = np.cross(y0, v)
    return x0, y0


def rotation_from_view_angle(view: NDArray[np.floating], angle: NDArray[np.floating]) -> NDArray[np.float64]:
    """Grasp rotations ``(..., 3, 3)`` (columns x, y, z of the grasp frame) from approach
    directions ``view`` ``(..., 3)`` and in-plane angles ``angle`` ``(...)`` radians."""
    v = np.asarray(view, dtype=np.float64)
    v = v / np.linalg.norm(v, axis=-1, keepdims=True)
    a = np.asarray(angle, dtype=np.float64)[..., None]
    x0, y0 = reference_axes(v)
    x = np.cos(a) * x0 + np.sin(a) * y0
    y = -np.sin(a) * x0 + np.cos(a) * y0
    return np.stack([x, y, v], axis=-1)


def view_angle_from_rotation(R: NDArray[np.floating]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Inverse of :func:`rotation_from_view_angle`: ``(view (..., 3), angle (...))``, angle in (-pi, pi]."""
    R = np.asarray(R, dtype=np.float64)
    v = R[..., :, 2]
    x0, y0 = reference_axes(v)
    x = R[..., :, 0]
    angle = np.arctan2(np.sum(x * y0, -1), np.sum(x * x0, -1))
    return v, angle


def flip_half_turn(R: NDArray[np.floating]) -> NDArray[np.float64]:
    """The equivalent grasp rotation turned by pi about its approach axis (x, y negated)."""
    R = np.array(R, dtype=np.float64, copy=True)
    R[..., :, 0] *= -1
    R[..., :, 1] *= -1
    return R


@dataclass
class Grasp:
    """One grasp: ``pose`` = ``T_frame_grasp`` ``(4, 4)``, opening ``width`` (m), ``quality`` in [0, 1]."""

    pose: NDArray[np.float64]
    width: float
    quality: float

    @property
    def center(self) -> NDArray[np.float64]:
        return self.pose[:3, 3]

    @property
    def approach(self) -> NDArray[np.float64]:
        return self.pose[:3, 2]


@dataclass
class GraspSet:
    """A batch of N grasps (in one frame, the world unless stated).

    centers: (N, 3) float64 metres; rotations: (N, 3, 3) grasp-frame axes as columns;
    widths: (N,) metres in [0, W_MAX]; qualities: (N,) in [0, 1].
    """

    centers: NDArray[np.float64]
    rotations: NDArray[np.float64]
    widths: NDArray[np.float64]
    qualities: NDArray[np.float64]
    extras: dict[str, NDArray] = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = len(self.centers)
        self.centers = np.asarray(self.centers, dtype=np.float64).reshape(n, 3)
        self.rotations = np.asarray(self.rotations, dtype=np.float64).reshape(n, 3, 3)
        self.widths = np.asarray(self.widths, dtype=np.float64).reshape(n)
        self.qualities = np.asarray(self.qualities, dtype=np.float64).reshape(n)

    @staticmethod
    def empty() -> GraspSet:
        return GraspSet(np.zeros((0, 3)), np.zeros((0, 3, 3)), np.zeros(0), np.zeros(0))

    def __len__(self) -> int:
        return len(self.centers)

    @property
    def poses(self) -> NDArray[np.float64]:
        return make_pose(self.rotations, self.centers)

    def best_index(self) -> int | None:
        return int(np.argmax(self.qualities)) if len(self) else None

    def best(self) -> Grasp | None:
        i = self.best_index()
        return None if i is None else self[i]

    def __getitem__(self, i: int) -> Grasp:
        return Grasp(make_pose(self.rotations[i], self.centers[i]), float(self.widths[i]), float(self.qualities[i]))

    def select(self, mask_or_idx: NDArray) -> GraspSet:
        return GraspSet(
            self.centers[mask_or_idx], self.rotations[mask_or_idx], self.widths[mask_or_idx],
            self.qualities[mask_or_idx], {k: v[mask_or_idx] for k, v in self.extras.items()},
        )

    def sorted(self) -> GraspSet:
        """By decreasing quality."""
        return self.select(np.argsort(-self.qualities, kind="stable"))
