"""Triangle meshes of the clutter objects and the table (pure numpy, no simulator).

Every object is convex: a box, an upright cylinder (a 32-gon prism) or a random convex "hull"
(a tapered prism over a random convex polygon). Object frame: origin at the centre of the mesh's
axis-aligned bounding box, z up, so an upright object rests with its frame ``height / 2`` above
the table. The same vertices feed the physics (convex collision shape), the renderers and the
scene display, so all three agree exactly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import ConvexHull

CYLINDER_SEGMENTS = 32


@dataclass(frozen=True)
class ShapeSpec:
    """One object's geometry in its own frame.

    kind: "box" | "cylinder" | "hull"; vertices (V, 3) float32 and faces (F, 3) int32 (outward
    counter-clockwise); footprint (P, 2) float64, the convex outline of the base in the object's
    xy plane (counter-clockwise); height: along z; half_extents (3,) for boxes.
    """

    kind: str
    vertices: NDArray[np.float32]
    faces: NDArray[np.int32]
    footprint: NDArray[np.float64]
    height: float

    @property
    def min_width(self) -> float:
        """Smallest horizontal width of the footprint (m), over all directions: graspability."""
        return float(min_polygon_width(self.footprint))


def hull_mesh(points: NDArray[np.floating]) -> tuple[NDArray[np.float32], NDArray[np.int32]]:
    """Convex hull of ``points`` (N, 3) as (vertices (V, 3) float32, faces (F, 3) int32), faces
    oriented outwards."""
    pts = np.asarray(points, dtype=np.float64)
    hull = ConvexHull(pts)
    used = np.unique(hull.simplices)
    remap = -np.ones(len(pts), dtype=np.int64)
    remap[used] = np.arange(len(used))
    verts = pts[used]
    faces = remap[hull.simplices]
    centroid = verts.mean(0)
    a, b, c = verts[faces[:, 0]], verts[faces[:, 1]], verts[faces[:, 2]]
    n = np.cross(b - a, c - a)
    flip = np.sum(n * (a - centroid), 1) < 0
    faces[flip] = faces[flip][:, ::-1]
    return verts.astype(np.float32), faces.astype(np.int32)


def box_mesh(half_extents: NDArray[np.floating]) -> tuple[NDArray[np.float32], NDArray[np.int32]]:
    """A box centred at the origin: 8 vertices, 12 triangles."""
    h = np.asarray(half_extents, dtype=np.float64)
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=np.float64) * h
    return hull_mesh(corners)


def prism_points(polygon: NDArray[np.floating], height: float, top_scale: float = 1.0,
                 top_shift: NDArray[np.floating] | None = None) -> NDArray[np.float64]:
    """Points of a (tapered) prism: ``polygon`` (P, 2) at z = -height/2 and scaled by ``top_scale``
    and shifted by ``top_shift`` (2,) at z = +height/2; shape (2P, 3)."""
    poly = np.asarray(polygon, dtype=np.float64)
    shift = np.zeros(2) if top_shift is None else np.asarray(top_shift, dtype=np.float64)
    bottom = np.c_[poly, np.full(len(poly), -height / 2)]
    top = np.c_[poly * top_scale + shift, np.full(len(poly), height / 2)]
    return np.vstack([bottom, top])


def centre_on_bbox(points: NDArray[np.float64]) -> NDArray[np.float64]:
    """Shift ``points`` (N, 3) so their axis-aligned bounding box is centred at the origin."""
    return points - 0.5 * (points.min(0) + points.max(0))


def convex_polygon(points: NDArray[np.floating]) -> NDArray[np.float64]:
    """Counter-clockwise convex hull (P, 2) of 2D ``points`` (N, 2)."""
    pts = np.asarray(points, dtype=np.float64)
    hull = ConvexHull(pts)
    return pts[hull.vertices]  # scipy returns 2D hull vertices counter-clockwise


def min_polygon_width(polygon: NDArray[np.floating]) -> float:
    """Minimum width of a convex polygon (P, 2): the smallest extent over its edge normals."""
    poly = np.asarray(polygon, dtype=np.float64)
    edges = np.roll(poly, -1, axis=0) - poly
    normals = np.stack([-edges[:, 1], edges[:, 0]], 1)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    proj = poly @ normals.T  # (P, E)
    return float(np.min(proj.max(0) - proj.min(0)))


def make_box(size: NDArray[np.floating]) -> ShapeSpec:
    """Box with full side lengths ``size`` (3,) (x, y, z)."""
    s = np.asarray(size, dtype=np.float64)
    v, f = box_mesh(s / 2)
    fp = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], dtype=np.float64) * s[:2] / 2
    return ShapeSpec("box", v, f, fp, float(s[2]))


def make_cylinder(radius: float, height: float, segments: int = CYLINDER_SEGMENTS) -> ShapeSpec:
    """Upright cylinder (axis along the object's z) as a ``segments``-gon prism."""
    a = np.arange(segments) * 2 * np.pi / segments
    poly = radius * np.stack([np.cos(a), np.sin(a)], 1)
    v, f = hull_mesh(prism_points(poly, height))
    return ShapeSpec("cylinder", v, f, poly, float(height))


def make_hull(rng: np.random.Generator, extent_xy: NDArray[np.floating], height: float) -> ShapeSpec:
    """Random convex object: a convex polygon of 6-10 points sampled in an ellipse with semi-axes
    ``extent_xy / 2``, extruded to ``height`` with a random taper (top scaled 0.6-1.0, shifted up
    to 15 % of the extent). Flat bottom and top, so it stands upright."""
    ext = np.asarray(extent_xy, dtype=np.float64) / 2
    n = int(rng.integers(6, 11))
    ang = np.sort(rng.uniform(0, 2 * np.pi, n))
    rad = np.sqrt(rng.uniform(0.55, 1.0, n))
    pts2 = np.stack([np.cos(ang), np.sin(ang)], 1) * rad[:, None] * ext
    poly = convex_polygon(pts2)
    scale = float(rng.uniform(0.6, 1.0))
    shift = rng.uniform(-0.15, 0.15, 2) * ext
    pts = centre_on_bbox(prism_points(poly, height, scale, shift))
    v, f = hull_mesh(pts)
    bottom = pts[: len(poly), :2]
    return ShapeSpec("hull", v, f, convex_polygon(np.vstack([bottom, pts[len(poly):, :2]])), float(height))


def sample_shape(rng: np.random.Generator) -> ShapeSpec:
    """A random graspable object (packed-scene style, as VGN's procedural boxes/cylinders plus hulls).

    Kinds are equally likely. Footprint extents 2.5-8 cm with the narrowest horizontal width
    below 7 cm (the Panda opens 8 cm); heights 4-12 cm, at most 2.5x the narrowest width so
    objects rarely topple.
    """
    kind = ("box", "cylinder", "hull")[int(rng.integers(3))]
    while True:
        if kind == "box":
            sx, sy = rng.uniform(0.025, 0.08, 2)
            narrow = min(sx, sy)
        elif kind == "cylinder":
            r = rng.uniform(0.015, 0.035)
            narrow = 2 * r
        else:
            ex = rng.uniform(0.03, 0.08, 2)
            narrow = float(min(ex)) * 0.8
        if narrow < 0.07:
            break
    h = float(rng.uniform(0.04, min(0.12, 2.5 * narrow + 0.01)))
    if kind == "box":
        return make_box(np.array([sx, sy, h]))
    if kind == "cylinder":
        return make_cylinder(float(r), h)
    return make_hull(rng, ex, h)
