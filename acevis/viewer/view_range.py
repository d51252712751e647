"""The views the model was trained on, and a hint when a queried view is outside them.

The shipped model learned from views of ``acevis datagen`` (:class:`acevis.train.datagen.DatagenConfig`):
cameras at most ``polar_max_deg`` from the vertical above the target, ``distance_min`` ..
``distance_max`` metres from the target's bbox centre, looking at it (the candidate views of every
policy lie inside). A query outside (e.g. the browser's default view from far away) is scored
anyway, but the number is an extrapolation: :func:`range_hint` says so, naming what is out.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

OFF_AXIS_MAX_DEG = 25.0
"""How far the optical axis may point away from the target's centre before the view counts as not
looking at it (training views look straight at it)."""


@dataclass(frozen=True)
class ViewRange:
    """Training views: polar angle from the vertical at most ``polar_max_deg``; camera distance to
    the target's centre ``distance_min`` .. ``distance_max`` metres; ``source`` names where the
    numbers came from."""

    polar_max_deg: float = 60.0
    distance_min: float = 0.30
    distance_max: float = 0.55
    source: str = "acevis datagen defaults"


def trained_range() -> ViewRange:
    """The view range of ``acevis datagen``'s defaults (what the shipped checkpoint was trained on);
    the numbers above when the training code is not importable."""
    try:
        from acevis.train.datagen import DatagenConfig
    except Exception:  # a viewer-only install
        return ViewRange(source="acevis datagen defaults (built in)")
    c = DatagenConfig()
    return ViewRange(float(c.polar_max_deg), float(c.distance_min), float(c.distance_max),
                     "acevis datagen defaults (DatagenConfig)")


def view_geometry(T_world_cam: NDArray[np.floating], centre: NDArray[np.floating]) -> tuple[float, float, float]:
    """(polar angle from the vertical in degrees, distance in metres, angle in degrees between the
    optical axis and the direction to ``centre`` (3,)) of a camera ``T_world_cam`` (4, 4), OpenCV
    axes (+z forward), world +z up."""
    T = np.asarray(T_world_cam, np.float64)
    off = T[:3, 3] - np.asarray(centre, np.float64)
    dist = float(np.linalg.norm(off))
    if dist < 1e-9:
        return 0.0, 0.0, 180.0
    polar = float(np.degrees(np.arccos(np.clip(off[2] / dist, -1.0, 1.0))))
    axis = T[:3, 2] / max(float(np.linalg.norm(T[:3, 2])), 1e-12)
    off_axis = float(np.degrees(np.arccos(np.clip(float(axis @ (-off / dist)), -1.0, 1.0))))
    return polar, dist, off_axis


def range_hint(T_world_cam: NDArray[np.floating], centre: NDArray[np.floating],
               rng: ViewRange | None = None) -> str | None:
    """A markdown line when the view ``T_world_cam`` (4, 4) is outside the training range around the
    target's centre (3,), naming each way it is out; None when it is inside."""
    r = rng or trained_range()
    polar, dist, off_axis = view_geometry(T_world_cam, centre)
    out = []
    if polar > r.polar_max_deg + 0.5:
        out.append(f"polar angle {polar:.0f}° (trained ≤ {r.polar_max_deg:.0f}°)")
    if not r.distance_min - 0.005 <= dist <= r.distance_max + 0.005:
        out.append(f"{dist:.2f} m from the target (trained {r.distance_min:.2f}–{r.distance_max:.2f} m)")
    if off_axis > OFF_AXIS_MAX_DEG:
        out.append(f"looks {off_axis:.0f}° away from the target's centre (trained views look at it)")
    if not out:
        return None
    return ("**outside the views the model was trained on:** " + "; ".join(out)
            + ". The score is an extrapolation: **query = chosen view** puts the camera back on a candidate.")
