"""Pure encodings of acevis records for the writers: a record in, messages out, no I/O.

* :mod:`.common`: what every display shares: depth in millimetres (and as a 16-bit PNG), the TSDF
  surface (marching-cubes mesh with vertex normals, near-surface voxel centres);
* :mod:`.mcap`: Foxglove protobuf messages per MCAP topic, for :class:`~acevis.record.McapSink`;
* :mod:`.rrd`: Rerun archetypes per entity path, for :class:`~acevis.record.RerunSink`.

The sinks only open files, keep time and hand these messages to their backend; names of topics,
frames and entity paths are in :mod:`acevis.record.layout`, colours in :mod:`acevis.record.palette`.
"""

from __future__ import annotations

from acevis.record.encoding.common import (
    SURFACE_BAND,
    SurfaceMesh,
    depth_to_mm,
    encode_depth_png,
    surface_mesh,
    surface_points,
    surface_voxels,
)

__all__ = [
    "SURFACE_BAND", "SurfaceMesh", "depth_to_mm", "encode_depth_png", "surface_mesh", "surface_points", "surface_voxels",
]
