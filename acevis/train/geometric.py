"""Label-preserving geometric rejection of grasp trials before physics (data generation only).

A floating-hand trial (:class:`acevis.sim.floating.FloatingHandTrials`) fails when the hand touches
anything at the pre-grasp pose or on the approach, and cannot succeed when the target is not
between the fingers. Both can be decided from the scene's exact geometry (every clutter object is a
convex mesh whose vertices are also its collision shape; the table top is the plane z = 0) without
simulating, *conservatively*:

* collision: a dense sample of the object surfaces lies inside a finger or palm box *shrunk* by
  ``margin`` and swept from the pre-grasp pose to the grasp, or a swept box reaches below the table
  top by more than ``margin``. The shrunk boxes sit inside the Panda's collision shapes, so such a
  grasp certainly touches (the trial would report collision_pregrasp / collision_approach);
* empty: no surface sample of the target lies in the closing region between the open fingers
  *grown* by ``grow`` (the trial would report closed_empty, slipped or lifted_other).

Anything else goes to physics. Boxes are in the grasp frame (+z approach, +y closing, origin between
the pads) with :data:`acevis.sim.hand.SIM_GRIPPER`'s measured dimensions.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from acevis.core.gripper import GripperGeometry


@dataclass(frozen=True)
class RejectionBoxes:
    """Test boxes (lo (3,), hi (3,)) in the grasp frame."""

    fingers: tuple[tuple[NDArray, NDArray], ...]
    palm: tuple[NDArray, NDArray]
    closing: tuple[NDArray, NDArray]

    @staticmethod
    def for_gripper(g: GripperGeometry, pregrasp: float = 0.05, margin: float = 0.002, grow: float = 0.004,
                    width: float | None = None) -> RejectionBoxes:
        w = g.max_width if width is None else width
        root, tip = g.finger_root_z, g.tip_offset
        fx = g.finger_width / 2 - margin
        z0, z1 = root + 2 * margin - pregrasp, tip - margin
        fingers = tuple(
            (np.array([-fx, s * (w / 2 + margin) if s > 0 else -(w / 2 + g.finger_thickness - margin), z0]),
             np.array([fx, w / 2 + g.finger_thickness - margin if s > 0 else -(w / 2 + margin), z1]))
            for s in (1, -1)
        )
        # the palm's collision hull (hand.obj) is bevelled at its bottom edges: test a central slab
        # that lies inside it (x +-1.5 cm, y +-8.8 cm, 0.4-4.5 cm above its bottom; checked against
        # the hull in tests/test_train_datagen.py)
        px, py = min(0.015, g.palm_size[0] / 2 - margin), min(0.088, g.palm_size[1] / 2 - 0.014)
        palm = (np.array([-px, -py, root - 0.045 - pregrasp]), np.array([px, py, root - 2 * margin]))
        closing = (np.array([-g.finger_width / 2 - grow, -w / 2 - grow, root - grow]),
                   np.array([g.finger_width / 2 + grow, w / 2 + grow, tip + grow]))
        return RejectionBoxes(fingers, palm, closing)


def sample_surface(vertices: NDArray[np.floating], faces: NDArray[np.integer], spacing: float,
                   rng: np.random.Generator) -> NDArray[np.float64]:
    """Area-weighted random points ``(N, 3)`` on a triangle mesh, about one per ``spacing^2``, plus
    the vertices and edge midpoints (so thin faces and corners are never missed)."""
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    n = max(int(area.sum() / spacing**2), 1)
    tri = rng.choice(len(f), size=n, p=area / area.sum())
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    pts = (1 - s)[:, None] * a[tri] + (s * (1 - r2))[:, None] * b[tri] + (s * r2)[:, None] * c[tri]
    edges = np.concatenate([(a + b) / 2, (b + c) / 2, (c + a) / 2])
    return np.concatenate([pts, v, edges])


def _corners(lo: NDArray, hi: NDArray) -> NDArray[np.float64]:
    return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])


def _rotated_in_box(d: NDArray[np.float64], rho2: NDArray[np.float64], ca: NDArray, sa: NDArray, lo: NDArray,
                    hi: NDArray) -> NDArray[np.bool_]:
    """Per angle (A,), whether any offset of ``d`` (n, 3) (view frame; ``rho2`` (n,) its squared
    xy norm) rotated into that angle's grasp frame (``R_z(a)^T d``; ``ca``, ``sa`` (A, 1)) lies in
    the box ``lo``-``hi``. Offsets whose xy norm no rotation can bring into the box's xy rectangle
    (1e-12 m^2 of slack) are dropped first."""
    near = np.hypot(max(lo[0], 0.0, -hi[0]), max(lo[1], 0.0, -hi[1])) ** 2 - 1e-12
    far = max(lo[0] ** 2, hi[0] ** 2) + max(lo[1] ** 2, hi[1] ** 2) + 1e-12
    d = d[(d[:, 2] >= lo[2]) & (d[:, 2] <= hi[2]) & (rho2 >= near) & (rho2 <= far)]
    if not len(d):
        return np.zeros(len(ca), bool)
    qx = ca * d[:, 0] + sa * d[:, 1]  # (A, n)
    qy = -sa * d[:, 0] + ca * d[:, 1]
    return ((qx >= lo[0]) & (qx <= hi[0]) & (qy >= lo[1]) & (qy <= hi[1])).any(1)


def reject_view(
    centres: NDArray[np.floating], view: NDArray[np.floating], angles: NDArray[np.floating],
    obstacle_points: NDArray[np.floating], target_points: NDArray[np.floating], boxes: RejectionBoxes,
    table_z: float = 0.0, margin: float = 0.002,
) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    """Which grasps certainly fail: ``(collides (C, A), empty (C, A))`` for every centre x angle.

    centres (C, 3) world; view (3,) the common approach direction; angles (A,) in-plane angles
    (grasp rotations = :func:`acevis.core.grasp.rotation_from_view_angle`); obstacle_points (N, 3)
    surface samples of every object (target included); target_points (M, 3) the target's.
    Per centre, the points of the z slab and cylinder around the approach axis that hold all boxes
    (a slice of the points sorted by view-frame z), then per box those whose distance from the
    axis lets some rotation reach it, are tested in each grasp frame; the same answer as testing
    every point in every frame (tests/test_train_datagen.py), ~25 % faster than the cylinder alone.
    """
    from acevis.core.grasp import reference_axes

    v = np.asarray(view, np.float64)
    v = v / np.linalg.norm(v)
    x0, y0 = reference_axes(v)
    Bv = np.stack([x0, y0, v], 1)  # view frame: R_grasp = Bv @ Rz(angle)
    c = np.asarray(centres, np.float64) @ Bv
    P = np.asarray(obstacle_points, np.float64) @ Bv
    Q = np.asarray(target_points, np.float64) @ Bv
    a = np.asarray(angles, np.float64)
    ca, sa = np.cos(a)[:, None], np.sin(a)[:, None]
    coll_boxes = (*boxes.fingers, boxes.palm)
    allb = np.concatenate([_corners(lo, hi) for lo, hi in (*coll_boxes, boxes.closing)])
    zmin, zmax = allb[:, 2].min(), allb[:, 2].max()
    r2 = float((allb[:, :2] ** 2).sum(1).max())
    C, A = len(c), len(a)
    collides = np.zeros((C, A), bool)
    empty = np.ones((C, A), bool)
    # points sorted by view-frame z: each centre's slab [zmin, zmax] is a slice (grown by a hair,
    # then the exact tests below keep the very points a full scan would)
    slabs = [(pts[np.argsort(pts[:, 2], kind="stable")], is_target) for pts, is_target in ((P, False), (Q, True))]
    for i in range(C):
        for pts, is_target in slabs:
            lo_i, hi_i = np.searchsorted(pts[:, 2], [c[i, 2] + zmin - 1e-9, c[i, 2] + zmax + 1e-9])
            d = pts[lo_i:hi_i] - c[i]
            rho2 = d[:, 0] ** 2 + d[:, 1] ** 2
            sel = (d[:, 2] >= zmin) & (d[:, 2] <= zmax) & (rho2 <= r2)
            if not sel.any():
                continue
            ds, rs = d[sel], rho2[sel]
            if is_target:
                empty[i] = ~_rotated_in_box(ds, rs, ca, sa, *boxes.closing)
            else:
                for lo, hi in coll_boxes[::-1]:  # the palm first; stop once every angle collides
                    collides[i] |= _rotated_in_box(ds, rs, ca, sa, lo, hi)
                    if collides[i].all():
                        break
    # the table: any shrunk swept box corner deeper than margin below the top
    from acevis.core.grasp import rotation_from_view_angle

    R = rotation_from_view_angle(np.broadcast_to(v, (A, 3)), a)  # (A, 3, 3)
    corners = np.concatenate([_corners(lo, hi) for lo, hi in coll_boxes])
    zc = np.einsum("aj,nj->an", R[:, 2, :], corners)  # world z offsets (A, n)
    table = (np.asarray(centres)[:, None, None, 2] + zc[None]) < table_z - margin
    return collides | table.any(-1), empty
