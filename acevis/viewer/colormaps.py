"""Colour maps for the viewer: depth and quality images, score and quality colours, colour bars.

Lookup tables come from matplotlib (imported once, lazily) and are applied with numpy indexing,
so colouring a 640x480 image costs a few milliseconds. Every function returns uint8 RGB.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from numpy.typing import NDArray

MISSING_RGB = np.array([40, 40, 40], np.uint8)
"""Pixels with no value (depth 0, NaN quality): dark grey."""
CHOSEN_RGB = (255, 0, 255)
"""The chosen next view (magenta, as in the Rerun recording)."""
BEST_GRASP_RGB = (0, 200, 255)
"""The best grasp of a step (cyan, as in the Rerun recording)."""
TARGET_RGB = (255, 140, 0)
"""The target object and its bbox (orange)."""
OBJECT_RGB = (170, 170, 190)
"""The other scene objects."""
UNREACHABLE_RGB = (150, 150, 150)
"""Candidate views the arm cannot reach."""
QUERY_RGB = (255, 220, 0)
"""The interactive query view (yellow)."""
OUTCOME_RGB = {"success": (30, 200, 60), "failure": (230, 40, 40)}
"""Executed grasp by outcome; anything else (not executable, aborted) is grey."""


@lru_cache(maxsize=8)
def lut(name: str) -> NDArray[np.uint8]:
    """``(256, 3)`` uint8 table of matplotlib colour map ``name`` (viridis, turbo, RdYlGn, ...)."""
    import matplotlib

    cmap = matplotlib.colormaps[name]
    return (cmap(np.linspace(0.0, 1.0, 256))[:, :3] * 255.0 + 0.5).astype(np.uint8)


def apply(values: NDArray[np.floating], vmin: float, vmax: float, name: str = "viridis") -> NDArray[np.uint8]:
    """Colours ``(..., 3)`` uint8 of ``values`` ``(...)`` mapped linearly from [vmin, vmax];
    non-finite values get :data:`MISSING_RGB`."""
    v = np.asarray(values, dtype=np.float64)
    finite = np.isfinite(v)
    span = max(float(vmax) - float(vmin), 1e-12)
    idx = np.clip(((np.where(finite, v, vmin) - vmin) / span * 255.0).round(), 0, 255).astype(np.intp)
    out = lut(name)[idx]
    out[~finite] = MISSING_RGB
    return out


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
    """``(H', W', 3)`` image of a quality map ``(H, W)`` in [0, 1] (viridis; NaN in dark grey)."""
    return upscale(apply(np.asarray(quality_map, dtype=np.float32), 0.0, 1.0, "viridis"), min_height)


def upscale(img: NDArray[np.uint8], min_height: int) -> NDArray[np.uint8]:
    """Repeat pixels by the smallest integer factor that makes ``img`` at least ``min_height`` tall."""
    if min_height <= 0 or img.shape[0] >= min_height:
        return img
    f = int(np.ceil(min_height / max(img.shape[0], 1)))
    return np.repeat(np.repeat(img, f, axis=0), f, axis=1)


def placeholder(text_rows: int = 60, width: int = 80) -> NDArray[np.uint8]:
    """A flat dark image standing in for a map that does not exist."""
    return np.full((text_rows, width, 3), MISSING_RGB, np.uint8)


def quality_colors(q: NDArray[np.floating]) -> NDArray[np.uint8]:
    """Grasp colours ``(N, 3)`` for qualities ``(N,)`` in [0, 1]: saturated red (0) -> yellow -> green
    (1), a hue ramp (a diverging map's pale middle would read as white grippers)."""
    h = np.clip(np.nan_to_num(np.asarray(q, dtype=np.float64), nan=0.0), 0.0, 1.0) / 3.0  # hue 0 .. 1/3
    s, v = 0.85, 0.9
    i = np.floor(h * 6.0)
    f = h * 6.0 - i
    p_, q_, t_ = v * (1 - s), v * (1 - s * f), v * (1 - s * (1 - f))
    rgb = np.where((i == 0)[..., None], np.stack([np.full_like(h, v), t_, np.full_like(h, p_)], -1),
                   np.stack([q_, np.full_like(h, v), np.full_like(h, p_)], -1))  # sectors 0 and 1 (hue < 120 deg)
    rgb = np.where((h >= 1.0 / 3.0)[..., None], np.array([p_, v, p_]), rgb)
    return (rgb * 255.0 + 0.5).astype(np.uint8)


def score_range(scores: NDArray[np.floating], reachable: NDArray[np.bool_] | None = None) -> tuple[float, float]:
    """(min, max) of the finite scores of reachable views; (0, 1) when there are none."""
    s = np.asarray(scores, dtype=np.float64)
    ok = np.isfinite(s) & (np.ones_like(s, bool) if reachable is None else np.asarray(reachable, bool))
    if not ok.any():
        return 0.0, 1.0
    lo, hi = float(s[ok].min()), float(s[ok].max())
    return (lo, hi) if hi > lo else (lo - 0.5 if lo != 0 else 0.0, hi + 0.5 if hi != 0 else 1.0)


def score_colors(scores: NDArray[np.floating], reachable: NDArray[np.bool_],
                 lo: float | None = None, hi: float | None = None) -> NDArray[np.uint8]:
    """Candidate-view colours ``(K, 3)``: viridis over [lo, hi] (default: the reachable scores'
    range), unreachable views grey."""
    s = np.asarray(scores, dtype=np.float64)
    r = np.asarray(reachable, bool)
    if lo is None or hi is None:
        lo, hi = score_range(s, r)
    out = apply(s, lo, hi, "viridis")
    out[~r] = UNREACHABLE_RGB
    return out


def colorbar_rgb(name: str = "viridis", width: int = 256, height: int = 14) -> NDArray[np.uint8]:
    """A horizontal colour bar image ``(height, width, 3)``, low values on the left."""
    row = apply(np.linspace(0.0, 1.0, width), 0.0, 1.0, name)
    return np.repeat(row[None], height, axis=0)
