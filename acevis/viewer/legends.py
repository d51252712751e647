"""Legends: colour bars with their range and unit, what a policy's candidate score means, and the
crop of a quality map to the target's pixels.

Every bar is drawn with the same colour function its image or layer uses (read from
:mod:`acevis.viewer.colormaps`, never a copy of the palette), so a legend cannot drift from what
it explains. Bars are ``(h, w, 3)`` uint8 images with the low end on the left; the labels (range,
unit) go into the markdown beside them, where the browser renders them crisply.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from acevis.viewer import colormaps as cm

BAR_WIDTH = 256
BAR_HEIGHT = 12

SCORE_UNITS: dict[str, str] = {
    "ace-nbv": "max imagined grasp quality, 0..1",
    "ace-nbv-no-geo-ray": "max imagined grasp quality, 0..1",
    "ace-nbv-no-nvs": "max imagined grasp quality, 0..1",
    "breyer-ig": "information gain: unobserved target voxels a view would see (a count)",
    "giga-nbv": "cos(angle between optical axis and best grasp's approach), -1..1",
    "top-view": "policy score",
    "initial-view": "policy score",
}
"""What the recorded candidate score of each built-in policy measures."""

VOXEL_TSDF_RANGE = (-0.5, 0.5)
"""The tsdf values (truncation units) the near-surface voxel layer shows, and its colour map."""
VOXEL_CMAP = "coolwarm"


def score_unit(policy: str | None) -> str:
    """The unit of ``policy``'s candidate score (see :data:`SCORE_UNITS`)."""
    return SCORE_UNITS.get(policy or "", "the policy's own score (see `acevis policies`)")


def _ramp(width: int = BAR_WIDTH) -> NDArray[np.float64]:
    return np.linspace(0.0, 1.0, width)


def _bar(row: NDArray[np.uint8], height: int = BAR_HEIGHT) -> NDArray[np.uint8]:
    return np.ascontiguousarray(np.broadcast_to(row[None], (height,) + row.shape))


def depth_bar(near: float, far: float, width: int = BAR_WIDTH) -> NDArray[np.uint8]:
    """The depth images' colours from ``near`` (left) to ``far`` (right) metres."""
    d = near + _ramp(width) * (far - near)
    return _bar(cm.depth_rgb(d[None].astype(np.float32), near, far)[0])


def quality_map_bar(width: int = BAR_WIDTH) -> NDArray[np.uint8]:
    """The quality maps' colours for quality 0 (left) .. 1 (right)."""
    return _bar(cm.quality_rgb(_ramp(width)[None].astype(np.float32))[0])


def grasp_bar(width: int = BAR_WIDTH) -> NDArray[np.uint8]:
    """The predicted grippers' colours for quality 0 (left) .. 1 (right)."""
    return _bar(np.asarray(cm.quality_colors(_ramp(width)), np.uint8))


def voxel_bar(width: int = BAR_WIDTH) -> NDArray[np.uint8]:
    """The near-surface voxels' colours for tsdf -0.5 (left, behind the surface) .. 0.5 (in front)."""
    lo, hi = VOXEL_TSDF_RANGE
    return _bar(cm.apply(lo + _ramp(width) * (hi - lo), lo, hi, VOXEL_CMAP))


def score_bar(width: int = BAR_WIDTH) -> NDArray[np.uint8]:
    """The candidate frustums' colours from the lowest (left) to the highest (right) reachable score."""
    return _bar(cm.score_colors(_ramp(width), np.ones(width, bool), 0.0, 1.0))


def swatch(rgb: tuple[int, int, int], width: int = 48) -> NDArray[np.uint8]:
    """A plain patch of colour ``rgb`` (a legend entry for one thing drawn in that colour)."""
    return _bar(np.tile(np.asarray(rgb, np.uint8)[None], (width, 1)))


def range_caption(lo: float, hi: float, unit: str, digits: int = 3) -> str:
    """``"0.30 .. 0.80 m"``-style caption of a bar (markdown)."""
    return f"{lo:.{digits}g} (left) .. {hi:.{digits}g} (right) {unit}".rstrip()


@dataclass(frozen=True)
class Crop:
    """Rows ``r0:r1`` and columns ``c0:c1`` of an ``(h, w)`` map."""

    r0: int
    r1: int
    c0: int
    c1: int
    h: int
    w: int

    @property
    def full(self) -> bool:
        return (self.r0, self.r1, self.c0, self.c1) == (0, self.h, 0, self.w)

    def describe(self) -> str:
        return "whole map" if self.full else f"zoomed to the target: rows {self.r0}-{self.r1 - 1}, " \
                                            f"columns {self.c0}-{self.c1 - 1} of {self.h}x{self.w}"


def target_crop(values: NDArray[np.floating], margin: int = 2, min_size: int = 8) -> Crop:
    """The box around the finite pixels of a map ``(h, w)`` (a quality map is NaN where no grasp
    centre projects, so finite = the target), grown by ``margin`` pixels, at least ``min_size``
    pixels and with the map's aspect ratio; the whole map when nothing is finite."""
    v = np.asarray(values)
    h, w = v.shape[:2]
    ok = np.asarray(np.isfinite(v) if v.ndim == 2 else np.isfinite(v).all(-1), dtype=bool)
    if not ok.any():
        return Crop(0, h, 0, w, h, w)
    rows, cols = np.flatnonzero(ok.any(1)), np.flatnonzero(ok.any(0))
    r0, r1 = int(rows[0]) - margin, int(rows[-1]) + 1 + margin
    c0, c1 = int(cols[0]) - margin, int(cols[-1]) + 1 + margin
    # grow the short side to the map's aspect ratio (and to min_size), centred, inside the map
    ch = max(r1 - r0, min_size, int(np.ceil((c1 - c0) * h / w)))
    cw = max(c1 - c0, int(np.ceil(ch * w / h)))
    ch = min(h, max(ch, int(np.ceil(cw * h / w))))
    cw = min(w, cw)
    r0 = int(np.clip((r0 + r1 - ch) // 2, 0, h - ch))
    c0 = int(np.clip((c0 + c1 - cw) // 2, 0, w - cw))
    return Crop(r0, r0 + ch, c0, c0 + cw, h, w)


def crop(img: NDArray, box: Crop) -> NDArray:
    """``img`` ``(h, w, ...)`` cut to ``box``."""
    return img[box.r0:box.r1, box.c0:box.c1]
