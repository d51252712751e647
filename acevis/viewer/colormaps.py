"""Colour maps for the viewer: depth and quality images, colour bars; the colours of grasps,
candidate views and objects are the shared palette (:mod:`acevis.record.palette`, re-exported here),
so the web app draws an episode as Rerun and Foxglove do.

Lookup tables come from matplotlib (imported once, lazily; viridis from the palette) and are
applied with numpy indexing, so colouring a 640x480 image costs a few milliseconds. Every function
returns uint8 RGB.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from numpy.typing import NDArray

from acevis.record.palette import (
    BEST_GRASP_RGB,
    CHOSEN_RGB,
    MISSING_RGB,
    OBJECT_RGB,
    OUTCOME_RGB,
    TARGET_RGB,
    TSDF_SURFACE_RGB,
    UNREACHABLE_RGB,
    VIRIDIS,
    apply_table,
    outcome_color,
    quality_colors,
    quality_map_rgb,
    score_colors,
    score_range,
)

__all__ = [
    "BEST_GRASP_RGB", "CHOSEN_RGB", "MISSING_RGB", "OBJECT_RGB", "OUTCOME_RGB", "QUERY_RGB", "TARGET_RGB",
    "TSDF_SURFACE_RGB", "UNREACHABLE_RGB", "apply", "colorbar_rgb", "depth_range", "depth_rgb", "lut",
    "outcome_color", "placeholder", "quality_colors", "quality_rgb", "score_colors", "score_range", "upscale",
]

QUERY_RGB = (25, 45, 235)
"""The interactive query view (deep blue, drawn larger than the candidates: the web app's own; not
a colour of the candidate scores' viridis, nor magenta = chosen, nor cyan = best grasp)."""


@lru_cache(maxsize=8)
def lut(name: str) -> NDArray[np.uint8]:
    """``(256, 3)`` uint8 table of matplotlib colour map ``name`` (viridis, turbo, RdYlGn, ...)."""
    if name == "viridis":
        return VIRIDIS
    import matplotlib

    cmap = matplotlib.colormaps[name]
    return (cmap(np.linspace(0.0, 1.0, 256))[:, :3] * 255.0 + 0.5).astype(np.uint8)


def apply(values: NDArray[np.floating], vmin: float, vmax: float, name: str = "viridis") -> NDArray[np.uint8]:
    """Colours ``(..., 3)`` uint8 of ``values`` ``(...)`` mapped linearly from [vmin, vmax] onto
    matplotlib's ``name``; non-finite values get :data:`MISSING_RGB`."""
    return apply_table(values, vmin, vmax, lut(name))


def depth_range(*depths: NDArray[np.floating] | None) -> tuple[float, float]:
    """A shared (near, far) for colouring depth images side by side: the smallest 2nd and the
    largest 98th percentile of each image's valid pixels (so a small image keeps its contrast)."""
    lo, hi = np.inf, -np.inf
    for d in depths:
        if d is None:
            continue
        a = np.asarray(d)
        v = a[np.isfinite(a) & (a > 0)]
        if v.size:
            p2, p98 = np.percentile(v, [2, 98])
            lo, hi = min(lo, float(p2)), max(hi, float(p98))
    if not np.isfinite(lo):
        return 0.0, 1.0
    return lo, max(hi, lo + 1e-3)


def depth_rgb(depth: NDArray[np.floating], near: float | None = None, far: float | None = None,
              min_height: int = 0) -> NDArray[np.uint8]:
    """``(H', W', 3)`` image of ``depth`` ``(H, W)`` metres (turbo, near = blue... far = red;
    0 = no return in dark grey), upscaled by an integer factor (nearest) to at least ``min_height``."""
    d = np.asarray(depth, dtype=np.float32)
    if near is None or far is None:
        near, far = depth_range(d)
    img = apply(np.where(d > 0, d, np.nan), near, far, "turbo")
    return upscale(img, min_height)


def quality_rgb(quality_map: NDArray[np.floating], min_height: int = 0) -> NDArray[np.uint8]:
    """``(H', W', 3)`` image of a quality map ``(H, W)`` in [0, 1] (the grasp-quality colours of
    :func:`quality_colors`; NaN in dark grey)."""
    return upscale(quality_map_rgb(quality_map), min_height)


def upscale(img: NDArray[np.uint8], min_height: int) -> NDArray[np.uint8]:
    """Repeat pixels by the smallest integer factor that makes ``img`` at least ``min_height`` tall."""
    if min_height <= 0 or img.shape[0] >= min_height:
        return img
    f = int(np.ceil(min_height / max(img.shape[0], 1)))
    return np.repeat(np.repeat(img, f, axis=0), f, axis=1)


def placeholder(text_rows: int = 60, width: int = 80) -> NDArray[np.uint8]:
    """A flat dark image standing in for a map that does not exist."""
    return np.full((text_rows, width, 3), MISSING_RGB, np.uint8)


def colorbar_rgb(name: str = "viridis", width: int = 256, height: int = 14) -> NDArray[np.uint8]:
    """A horizontal colour bar image ``(height, width, 3)``, low values on the left."""
    row = apply(np.linspace(0.0, 1.0, width), 0.0, 1.0, name)
    return np.repeat(row[None], height, axis=0)
