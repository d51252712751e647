"""Hard scene families (the paper's Table 2 in simulation): arranged scenes where the view decides
the grasp, each a seeded generator with small perturbations (pure numpy, no simulator).

The paper's Table 1 scenes can "always be grasped from the top"; its real-robot Table 2 used five
arranged scenes with heavy occlusion and targets that only some approach directions can hold. The
five families here are modelled on those setups, in the world frame of :mod:`acevis.sim.world`
(robot base at the origin facing +x, table top z = 0, the initial camera on the robot's side
looking down at 30 deg), with the target ``obj_0`` about 4 cm beyond the workspace centre:

==================  ===========================================================================
family              what blocks a grasp from above, and what the view has to find
==================  ===========================================================================
``shelf``           a board on four legs 6.5-8 cm above the target hides its top from every
                    high view and blocks a top-down hand; a box stands behind it
``overhang``        the target stands against a tall wall with a slab cantilevered over it; a
                    tall neighbour on one side
``cubby``           a box open only towards the robot (back, two sides, a roof reaching 3-4.5 cm
                    beyond the opening) holds the target near its opening
``tall-neighbours`` a long box (9-11 cm, wider than the 8 cm hand) between two 18-22 cm boxes
                    4-5 cm away: from above the 20 cm palm hits the neighbours; from the front
                    the fingers slide into the gaps
``corner``          the same long box in a corner of two static walls (the side wall ends 1 cm
                    short of its front), a tall box on its open side
==================  ===========================================================================

Static fixtures (boards, walls, legs) are named ``fixture_<what>``: they are part of the scene
(rendered, fused, collided with) but never targets. Objects keep the ``obj_<i>`` names. Each
instance also perturbs the arm's initial view (polar angle +-4 deg, azimuth +-6 deg, distance
+-3 cm). The same (family, seed, attempt) always gives the same instance.

A scene set (``SimConfig.scenes``) is ``packed`` (the random packed clutter of Table 1), one
family ``hard:<family>``, or ``hard`` (all five: episode seed ``s`` uses family ``s % 5``, so any
5 consecutive seeds hold one instance of each).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from acevis.sim.clutter import PlacedObject
from acevis.sim.shapes import ShapeSpec, make_box, make_cylinder

FAMILIES: tuple[str, ...] = ("shelf", "overhang", "cubby", "tall-neighbours", "corner")
"""The hard families, in the order ``hard`` cycles through them by seed."""
PACKED = "packed"
HARD = "hard"
TARGET = "obj_0"
"""Every hard instance's target."""
FIXTURE_PREFIX = "fixture_"
TARGET_OFFSET_X = 0.04
"""The target sits this far beyond the workspace centre (m, +x): room in front for the hand."""


class SceneSetError(ValueError):
    """A scene set that names no scenes (``SimConfig.scenes``)."""


def scene_set_names() -> list[str]:
    """Every valid ``SimConfig.scenes`` value."""
    return [PACKED, HARD, *(f"{HARD}:{f}" for f in FAMILIES)]


def check_scene_set(text: str) -> str:
    """``text`` if it is a scene set, else :class:`SceneSetError` naming the choices."""
    if text not in scene_set_names():
        raise SceneSetError(f"unknown scene set {text!r}: choose one of {', '.join(scene_set_names())}")
    return text


def family_of(scenes: str, seed: int) -> str | None:
    """The hard family of episode ``seed`` in scene set ``scenes`` (None for ``packed``)."""
    check_scene_set(scenes)
    if scenes == PACKED:
        return None
    if scenes == HARD:
        return FAMILIES[int(seed) % len(FAMILIES)]
    return scenes.split(":", 1)[1]


@dataclass(frozen=True)
class HardInstance:
    """One generated instance: its ``layout`` (fixtures static), the ``target`` name and the
    initial view's perturbation (``d_polar_deg``, ``d_azimuth_deg``, ``d_distance`` m)."""

    family: str
    layout: list[PlacedObject]
    target: str
    d_polar_deg: float
    d_azimuth_deg: float
    d_distance: float

    @property
    def fixtures(self) -> list[str]:
        return [p.name for p in self.layout if p.static]


# --- building blocks ------------------------------------------------------------------------------


def _static_box(name: str, lo: NDArray[np.floating] | list[float], hi: NDArray[np.floating] | list[float]) -> PlacedObject:
    """An axis-aligned static box between world corners ``lo`` and ``hi`` (3,)."""
    lo_, hi_ = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    c = (lo_ + hi_) / 2
    return PlacedObject(FIXTURE_PREFIX + name, make_box(hi_ - lo_), c[:2], 0.0, z=float(c[2]), static=True)


def _object(i: int, shape: ShapeSpec, xy: tuple[float, float], yaw: float = 0.0) -> PlacedObject:
    return PlacedObject(f"obj_{i}", shape, np.array(xy, np.float64), float(yaw))


def _upright_target(rng: np.random.Generator) -> tuple[ShapeSpec, float, float, float]:
    """A box or cylinder 4-6.5 cm across (graspable across y), 6-10 cm tall: (shape, x extent,
    y extent, yaw)."""
    h = float(rng.uniform(0.06, 0.10))
    if rng.random() < 0.5:
        sx, sy = float(rng.uniform(0.04, 0.065)), float(rng.uniform(0.04, 0.06))
        yaw = float(rng.uniform(-0.15, 0.15))
        return make_box(np.array([sx, sy, h])), sx, sy, yaw
    r = float(rng.uniform(0.02, 0.03))
    return make_cylinder(r, h), 2 * r, 2 * r, 0.0


def _long_target(rng: np.random.Generator, lo: float = 0.09, hi: float = 0.11) -> tuple[ShapeSpec, float, float]:
    """A box longer along x than the hand opens (``lo``-``hi``), 4.5-6 cm along y, 5-7 cm tall."""
    sx, sy, h = float(rng.uniform(lo, hi)), float(rng.uniform(0.045, 0.06)), float(rng.uniform(0.05, 0.07))
    return make_box(np.array([sx, sy, h])), sx, sy


NEIGHBOUR_GAP = (0.04, 0.05)
"""Gap (m) between the long target and a tall neighbour or wall beside it: room for a finger of
the 8 cm-open hand (1.5 cm beyond a 5 cm target, 2 cm thick), not for the 20 cm palm above."""


def _board_gap(rng: np.random.Generator) -> float:
    """Clearance between the target's top and a board over it (m): below the 13 cm a top-down hand
    needs with its pre-grasp, above the 5 cm lift of the hard-scene preset."""
    return float(rng.uniform(0.065, 0.08))


# --- the families -------------------------------------------------------------------------------


def _shelf(rng: np.random.Generator, xt: float, yt: float) -> tuple[list[PlacedObject], str]:
    shape, tx, ty, yaw = _upright_target(rng)
    z0 = shape.height + _board_gap(rng)
    front, back = xt - tx / 2 - rng.uniform(0.05, 0.07), xt + tx / 2 + rng.uniform(0.07, 0.09)
    yc, half = yt + rng.uniform(-0.01, 0.01), 0.15
    out = [_object(0, shape, (xt, yt), yaw),
           _static_box("shelf_board", [front, yc - half, z0], [back, yc + half, z0 + 0.015])]
    for k, (x, y) in enumerate([(front + 0.01, yc - half + 0.01), (front + 0.01, yc + half - 0.01),
                                (back - 0.01, yc - half + 0.01), (back - 0.01, yc + half - 0.01)]):
        out.append(_static_box(f"shelf_leg_{k}", [x - 0.01, y - 0.01, 0.0], [x + 0.01, y + 0.01, z0]))
    bs = np.array([rng.uniform(0.03, 0.05), rng.uniform(0.05, 0.09), rng.uniform(0.04, z0 - 0.03)])
    out.append(_object(1, make_box(bs), (xt + tx / 2 + 0.015 + bs[0] / 2, yt + rng.uniform(-0.03, 0.03))))
    return out, TARGET


def _overhang(rng: np.random.Generator, xt: float, yt: float) -> tuple[list[PlacedObject], str]:
    shape, tx, ty, yaw = _upright_target(rng)
    wall_x = xt + tx / 2 + rng.uniform(0.004, 0.008)
    z0 = shape.height + _board_gap(rng)
    out = [_object(0, shape, (xt, yt), yaw),
           _static_box("wall", [wall_x, yt - 0.2, 0.0], [wall_x + 0.02, yt + 0.2, 0.28]),
           _static_box("overhang", [xt - tx / 2 - rng.uniform(0.03, 0.05), yt - 0.12, z0], [wall_x, yt + 0.12, z0 + 0.015])]
    side = 1.0 if rng.random() < 0.5 else -1.0
    ns = np.array([tx * 0.9, rng.uniform(0.04, 0.05), rng.uniform(0.12, 0.15)])
    gap = rng.uniform(0.035, 0.045)
    out.append(_object(1, make_box(ns), (xt + tx * 0.05, yt + side * (ty / 2 + gap + ns[1] / 2))))
    return out, TARGET


def _cubby(rng: np.random.Generator, xt: float, yt: float) -> tuple[list[PlacedObject], str]:
    shape, tx, ty, yaw = _upright_target(rng)
    z0 = shape.height + _board_gap(rng)
    opening = xt - tx / 2 - rng.uniform(0.0, 0.015)
    back = xt + tx / 2 + rng.uniform(0.02, 0.04)
    inner = rng.uniform(0.12, 0.13)
    yc = yt + rng.uniform(-0.005, 0.005)
    t = 0.015
    out = [_object(0, shape, (xt, yt), yaw),
           _static_box("cubby_back", [back, yc - inner - t, 0.0], [back + t, yc + inner + t, z0 + t]),
           _static_box("cubby_left", [opening, yc + inner, 0.0], [back, yc + inner + t, z0]),
           _static_box("cubby_right", [opening, yc - inner - t, 0.0], [back, yc - inner, z0]),
           _static_box("cubby_roof", [opening - rng.uniform(0.03, 0.045), yc - inner - t, z0],
                       [back, yc + inner + t, z0 + t])]
    return out, TARGET


def _tall_neighbours(rng: np.random.Generator, xt: float, yt: float) -> tuple[list[PlacedObject], str]:
    shape, sx, sy = _long_target(rng)
    out = [_object(0, shape, (xt, yt))]
    for i, side in ((1, 1.0), (2, -1.0)):
        ns = np.array([sx, rng.uniform(0.04, 0.05), rng.uniform(0.18, 0.22)])
        gap = rng.uniform(*NEIGHBOUR_GAP)
        out.append(_object(i, make_box(ns), (xt, yt + side * (sy / 2 + gap + ns[1] / 2))))
    return out, TARGET


def _corner(rng: np.random.Generator, xt: float, yt: float) -> tuple[list[PlacedObject], str]:
    shape, sx, sy = _long_target(rng, 0.085, 0.10)
    side = 1.0 if rng.random() < 0.5 else -1.0
    back = xt + sx / 2 + rng.uniform(0.02, 0.03)
    wall_y = yt + side * (sy / 2 + rng.uniform(*NEIGHBOUR_GAP))
    ylo, yhi = sorted([wall_y, wall_y + side * 0.02])
    out = [_object(0, shape, (xt, yt)),
           _static_box("corner_back", [back, yt - 0.16, 0.0], [back + 0.02, yt + 0.16, 0.25]),
           _static_box("corner_side", [xt - sx / 2 + 0.01, ylo, 0.0], [back, yhi, 0.25])]
    ns = np.array([sx, rng.uniform(0.04, 0.05), rng.uniform(0.18, 0.22)])
    gap = rng.uniform(*NEIGHBOUR_GAP)
    out.append(_object(1, make_box(ns), (xt, yt - side * (sy / 2 + gap + ns[1] / 2))))
    return out, TARGET


GENERATORS: dict[str, Callable[[np.random.Generator, float, float], tuple[list[PlacedObject], str]]] = {
    "shelf": _shelf, "overhang": _overhang, "cubby": _cubby, "tall-neighbours": _tall_neighbours, "corner": _corner,
}


def make_instance(family: str, seed: int, attempt: int = 0,
                  workspace_center: tuple[float, ...] = (0.40, 0.0)) -> HardInstance:
    """The instance of ``family`` for ``(seed, attempt)``: target position jittered by +-1.5 cm
    (x) and +-2 cm (y) about 4 cm beyond ``workspace_center``, every size and gap drawn in its
    family's range, and the initial view's perturbation."""
    if family not in GENERATORS:
        raise SceneSetError(f"unknown hard scene family {family!r}: choose one of {', '.join(FAMILIES)}")
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), int(attempt), FAMILIES.index(family), 0x4A4D]))
    xt = float(workspace_center[0]) + TARGET_OFFSET_X + float(rng.uniform(-0.015, 0.015))
    yt = float(workspace_center[1]) + float(rng.uniform(-0.02, 0.02))
    layout, target = GENERATORS[family](rng, xt, yt)
    return HardInstance(family, layout, target, float(rng.uniform(-4, 4)), float(rng.uniform(-6, 6)),
                        float(rng.uniform(-0.03, 0.03)))


__all__ = ["FAMILIES", "FIXTURE_PREFIX", "GENERATORS", "HARD", "PACKED", "TARGET", "HardInstance", "SceneSetError",
           "check_scene_set", "family_of", "make_instance", "scene_set_names"]
