"""Small recorded sessions for the bag format and inspect-bag tests (no simulator).

Six views of the 4 cm sphere on the table (tests/conftest.py's exact depth, whole millimetres,
with a few dropped pixels like a real depth camera): five on a 30 deg circle 0.34 m from the
centre, one straight above at 0.36 m. 160x120 depth, one frame every 0.5 s.
"""

from __future__ import annotations

import numpy as np
from record_fixtures import BBOX, CENTER, render  # noqa: F401  (BBOX: the target of these views)

from acevis.core.geometry import CameraIntrinsics, look_at, task_frame_for_bbox
from acevis.core.records import Observation
from acevis.core.tsdf import TSDFVolume
from acevis.core.views import circle_views

INTR = CameraIntrinsics.from_fov(160, 120, 42.5)
POSES = np.concatenate([circle_views(BBOX, 5), look_at([0.5, 0.0, 0.4], CENTER)[None]])


def observations() -> list[Observation]:
    rng = np.random.default_rng(7)
    out = []
    for k, T in enumerate(POSES):
        d = np.round(render(INTR, T).astype(np.float64) * 1000.0) / 1000.0
        d[rng.random(d.shape) < 0.03] = 0.0  # dropped returns: zero runs for RVL, holes for the TSDF
        out.append(Observation(d.astype(np.float32), INTR, T, stamp=0.5 * k))
    return out


def fuse(src) -> tuple[np.ndarray, np.ndarray]:
    """(tsdf, weight) 40^3 of every recorded frame of a BagSource (in its order)."""
    vol = TSDFVolume(task_frame_for_bbox(src.target_bbox))
    for i, f in enumerate(src.frames):
        vol.integrate(src.depth(i), src.intrinsics, f.T_base_cam)
    return vol.tsdf.numpy().copy(), vol.weight.numpy().copy()
