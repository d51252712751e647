"""The one palette of acevis: the colours an episode is drawn in, the same in Rerun and Foxglove
(through the sinks) and in the web app (:mod:`acevis.viewer`).

* grasp quality in [0, 1] (grippers and quality maps): saturated red (0) -> yellow -> green (1), a
  hue ramp (:func:`quality_colors`; a diverging map's pale middle would read as white grippers);
* candidate-view scores: viridis over the reachable views' range, unreachable views grey
  (:func:`score_colors`);
* fixed colours: the chosen view magenta, the best grasp cyan, the target orange, the other
  objects grey-blue, the TSDF surface light blue, the executed grasp by its outcome.

Fixed colours are ``(r, g, b)`` tuples of ints, mapped ones uint8 arrays ``(..., 3)``; :func:`rgba`
adds an alpha channel for the writers that want one. Pure numpy: the viridis table is stored here
(matplotlib's, 256 entries), so the sinks need no matplotlib.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

CHOSEN_RGB = (255, 0, 255)
"""The chosen next view (magenta)."""
BEST_GRASP_RGB = (0, 200, 255)
"""The best grasp of a step (cyan)."""
TARGET_RGB = (255, 140, 0)
"""The target object and its bbox (orange)."""
OBJECT_RGB = (170, 170, 190)
"""The other scene objects."""
UNREACHABLE_RGB = (150, 150, 150)
"""Candidate views the arm cannot reach (grey)."""
TSDF_SURFACE_RGB = (110, 170, 230)
"""The TSDF's zero level set (mesh or near-surface points)."""
MISSING_RGB = (40, 40, 40)
"""Pixels with no value (depth 0, NaN quality) in opaque images: dark grey."""
OUTCOME_RGB = {"success": (30, 200, 60), "failure": (230, 40, 40)}
"""The executed grasp by outcome; anything else (not executable, aborted) is :data:`UNREACHABLE_RGB` grey."""

_VIRIDIS_HEX = (
    "44015444025645045745055946075a46085c460a5d460b5e470d60470e61471063471164471365481467481668481769"
    "48186a481a6c481b6d481c6e481d6f481f70482071482173482374482475482576482677482878482979472a7a472c7a"
    "472d7b472e7c472f7d46307e46327e46337f463480453581453781453882443983443a83443b84433d84433e85423f85"
    "4240864241864142874144874045884046883f47883f48893e49893e4a893e4c8a3d4d8a3d4e8a3c4f8a3c508b3b518b"
    "3b528b3a538b3a548c39558c39568c38588c38598c375a8c375b8d365c8d365d8d355e8d355f8d34608d34618d33628d"
    "33638d32648e32658e31668e31678e31688e30698e306a8e2f6b8e2f6c8e2e6d8e2e6e8e2e6f8e2d708e2d718e2c718e"
    "2c728e2c738e2b748e2b758e2a768e2a778e2a788e29798e297a8e297b8e287c8e287d8e277e8e277f8e27808e26818e"
    "26828e26828e25838e25848e25858e24868e24878e23888e23898e238a8d228b8d228c8d228d8d218e8d218f8d21908d"
    "21918c20928c20928c20938c1f948c1f958b1f968b1f978b1f988b1f998a1f9a8a1e9b8a1e9c891e9d891f9e891f9f88"
    "1fa0881fa1881fa1871fa28720a38620a48621a58521a68522a78522a88423a98324aa8325ab8225ac8226ad8127ad81"
    "28ae8029af7f2ab07f2cb17e2db27d2eb37c2fb47c31b57b32b67a34b67935b77937b87838b9773aba763bbb753dbc74"
    "3fbc7340bd7242be7144bf7046c06f48c16e4ac16d4cc26c4ec36b50c46a52c56954c56856c66758c7655ac8645cc863"
    "5ec96260ca6063cb5f65cb5e67cc5c69cd5b6ccd5a6ece5870cf5773d05675d05477d1537ad1517cd2507fd34e81d34d"
    "84d44b86d54989d5488bd6468ed64590d74393d74195d84098d83e9bd93c9dd93ba0da39a2da37a5db36a8db34aadc32"
    "addc30b0dd2fb2dd2db5de2bb8de29bade28bddf26c0df25c2df23c5e021c8e020cae11fcde11dd0e11cd2e21bd5e21a"
    "d8e219dae319dde318dfe318e2e418e5e419e7e419eae51aece51befe51cf1e51df4e61ef6e620f8e621fbe723fde725"
)
VIRIDIS = np.frombuffer(bytes.fromhex("".join(_VIRIDIS_HEX)), np.uint8).reshape(256, 3)
"""matplotlib's viridis as a ``(256, 3)`` uint8 table (entry i at i / 255, rounded)."""


def rgba(rgb: NDArray[np.uint8] | tuple[int, int, int], alpha: int = 255) -> NDArray[np.uint8]:
    """``(..., 4)`` uint8: the colours ``rgb`` ``(..., 3)`` with a constant ``alpha``."""
    c = np.asarray(rgb, np.uint8)
    out = np.empty(c.shape[:-1] + (4,), np.uint8)
    out[..., :3] = c
    out[..., 3] = alpha
    return out


def outcome_color(outcome: str) -> tuple[int, int, int]:
    """RGB of an executed grasp with outcome ``outcome`` (a :class:`GraspOutcome` value)."""
    return OUTCOME_RGB.get(str(outcome), UNREACHABLE_RGB)


def apply_table(values: NDArray[np.floating], vmin: float, vmax: float, table: NDArray[np.uint8] = VIRIDIS
                ) -> NDArray[np.uint8]:
    """Colours ``(..., 3)`` uint8 of ``values`` ``(...)`` mapped linearly from [vmin, vmax] onto the
    ``(T, 3)`` ``table`` (nearest entry); non-finite values get :data:`MISSING_RGB`."""
    v = np.asarray(values, dtype=np.float64)
    finite = np.isfinite(v)
    span = max(float(vmax) - float(vmin), 1e-12)
    n = len(table) - 1
    idx = np.clip(((np.where(finite, v, vmin) - vmin) / span * n).round(), 0, n).astype(np.intp)
    out = np.asarray(table, np.uint8)[idx]
    out[~finite] = MISSING_RGB
    return out


def quality_colors(q: NDArray[np.floating]) -> NDArray[np.uint8]:
    """Grasp colours ``(..., 3)`` for qualities ``(...)`` in [0, 1] (clipped; NaN as 0): saturated red
    (0) -> yellow -> green (1), a hue ramp from 0 to 120 degrees."""
    h = np.clip(np.nan_to_num(np.asarray(q, dtype=np.float64), nan=0.0), 0.0, 1.0) / 3.0  # hue 0 .. 1/3
    s, v = 0.85, 0.9
    i = np.floor(h * 6.0)
    f = h * 6.0 - i
    p_, q_, t_ = v * (1 - s), v * (1 - s * f), v * (1 - s * (1 - f))
    rgb = np.where((i == 0)[..., None], np.stack([np.full_like(h, v), t_, np.full_like(h, p_)], -1),
                   np.stack([q_, np.full_like(h, v), np.full_like(h, p_)], -1))  # sectors 0 and 1 (hue < 120 deg)
    rgb = np.where((h >= 1.0 / 3.0)[..., None], np.array([p_, v, p_]), rgb)
    return (rgb * 255.0 + 0.5).astype(np.uint8)


def quality_map_rgb(qmap: NDArray[np.floating]) -> NDArray[np.uint8]:
    """An (h, w) quality map in [0, 1] as an (h, w, 3) image; NaN (no grasp projects) in :data:`MISSING_RGB`."""
    q = np.asarray(qmap, np.float64)
    img = quality_colors(q)
    img[~np.isfinite(q)] = MISSING_RGB
    return img


def quality_map_rgba(qmap: NDArray[np.floating]) -> NDArray[np.uint8]:
    """An (h, w) quality map in [0, 1] as an (h, w, 4) image; NaN (no grasp projects) is transparent."""
    q = np.asarray(qmap, np.float64)
    img = rgba(quality_colors(q))
    img[~np.isfinite(q), 3] = 0
    return img


def score_range(scores: NDArray[np.floating], reachable: NDArray[np.bool_] | None = None) -> tuple[float, float]:
    """(min, max) of the finite scores of reachable views; (0, 1) when there are none; widened
    around equal scores so they still map to the middle of a colour bar."""
    s = np.asarray(scores, dtype=np.float64)
    ok = np.isfinite(s) & (np.ones_like(s, bool) if reachable is None else np.asarray(reachable, bool))
    if not ok.any():
        return 0.0, 1.0
    lo, hi = float(s[ok].min()), float(s[ok].max())
    return (lo, hi) if hi > lo else (lo - 0.5 if lo != 0 else 0.0, hi + 0.5 if hi != 0 else 1.0)


def score_colors(scores: NDArray[np.floating], reachable: NDArray[np.bool_],
                 lo: float | None = None, hi: float | None = None) -> NDArray[np.uint8]:
    """Candidate-view colours ``(K, 3)``: viridis over [lo, hi] (default: :func:`score_range`, the
    reachable scores' range), unreachable views :data:`UNREACHABLE_RGB`."""
    s = np.asarray(scores, dtype=np.float64)
    r = np.asarray(reachable, bool)
    if lo is None or hi is None:
        lo, hi = score_range(s, r)
    out = apply_table(s, lo, hi, VIRIDIS)
    out[~r] = UNREACHABLE_RGB
    return out
