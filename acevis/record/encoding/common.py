"""Encodings every display of an episode shares: depth as millimetres, the TSDF's surface.

Pure numpy (marching cubes from scikit-image, imported by the snapshot when a mesh is asked for).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from acevis.core.geometry import vertex_normals
from acevis.core.tsdf import TSDFSnapshot

SURFACE_BAND = 0.5
"""Near-surface voxels: observed, ``|tsdf| < SURFACE_BAND`` (in truncation units)."""


def depth_to_mm(depth: NDArray[np.floating]) -> NDArray[np.uint16]:
    """``depth`` (H, W) metres as uint16 millimetres (rounded; NaN and no return 0; clipped at 65.535 m)."""
    d = np.nan_to_num(np.asarray(depth, np.float64), nan=0.0)
    return np.clip(np.round(d * 1000.0), 0, 65535).astype(np.uint16)


def encode_depth_png(depth: NDArray[np.floating]) -> bytes:
    """16-bit PNG of ``depth`` (H, W) metres as millimetres (:func:`depth_to_mm`)."""
    mm = depth_to_mm(depth)
    try:
        import cv2

        ok, buf = cv2.imencode(".png", mm, [cv2.IMWRITE_PNG_COMPRESSION, 1])
        if ok:
            return buf.tobytes()
    except ImportError:
        pass
    import io

    from PIL import Image

    out = io.BytesIO()
    Image.fromarray(mm).save(out, format="PNG", compress_level=1)
    return out.getvalue()


@dataclass
class SurfaceMesh:
    """The TSDF's zero level set in the world frame: ``vertices`` (V, 3) float32, ``faces`` (F, 3)
    int32, area-weighted unit ``normals`` (V, 3) float32 (empty arrays when there is no surface).
    Every display draws this one surface (Rerun's mesh, the web app's)."""

    vertices: NDArray[np.float32]
    faces: NDArray[np.int32]
    normals: NDArray[np.float32]


def surface_mesh(tsdf: TSDFSnapshot, with_normals: bool = True) -> SurfaceMesh:
    """Marching cubes over the observed voxels of ``tsdf`` (:meth:`TSDFSnapshot.surface_mesh`),
    world frame, with vertex normals (zeros unless ``with_normals``)."""
    v, f = tsdf.surface_mesh(world=True)
    v, f = np.asarray(v, np.float32), np.asarray(f, np.int32)
    return SurfaceMesh(v, f, vertex_normals(v, f) if with_normals and len(f) else np.zeros_like(v))


def surface_points(tsdf: TSDFSnapshot) -> NDArray[np.float32]:
    """Centres (N, 3) float32, world, of the near-surface voxels (:data:`SURFACE_BAND`)."""
    return np.asarray(tsdf.surface_points(band=SURFACE_BAND, world=True), np.float32)


def surface_voxels(tsdf: TSDFSnapshot) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """The near-surface voxels' centres (N, 3) float32 world (:func:`surface_points`) and their
    tsdf values (N,) float32, in the same order."""
    mask = (tsdf.weight > 0) & (np.abs(tsdf.tsdf) < SURFACE_BAND)
    return surface_points(tsdf), np.asarray(tsdf.tsdf[mask], np.float32)
