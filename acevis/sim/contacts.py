"""Contact queries on the shared SAPIEN scene, by entity id (``entity.per_scene_id``)."""

from __future__ import annotations

from collections.abc import Collection
from typing import Any

TOUCH_TOLERANCE = 1e-3
"""Two shapes "touch" when a contact point's separation is below this (m); PhysX reports contacts
up to the contact offset (4 mm) apart."""


def touching_pairs(scene: Any, ids: Collection[int], tol: float = TOUCH_TOLERANCE) -> set[tuple[int, int]]:
    """``(own id, other id)`` for every contact between an entity in ``ids`` and any other entity
    (not in ``ids``) with a point closer than ``tol``. Valid after a physics step."""
    out: set[tuple[int, int]] = set()
    for c in scene.get_contacts():
        a = c.bodies[0].entity.per_scene_id
        b = c.bodies[1].entity.per_scene_id
        ina, inb = a in ids, b in ids
        if ina == inb:
            continue
        if any(p.separation < tol for p in c.points):
            out.add((a, b) if ina else (b, a))
    return out


def touches(scene: Any, ids: Collection[int], others: Collection[int] | None = None,
            tol: float = TOUCH_TOLERANCE) -> bool:
    """Whether any entity in ``ids`` touches another entity (one of ``others`` if given)."""
    pairs = touching_pairs(scene, ids, tol)
    if others is None:
        return bool(pairs)
    return any(b in others for _, b in pairs)
