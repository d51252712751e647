"""Model-free antipodal grasp detection on the TSDF (batched torch).

The detector samples thousands of parallel-jaw grasp candidates around the target, rejects those
whose gripper would hit an obstacle (observed occupied space, and unobserved space that is likely
solid, see below), and scores the rest by how antipodal, well supported, clear and observed their
contacts are and how much of the fingers' volume was never seen. Everything runs as a few batched
tensor passes (trilinear ``grid_sample`` over all candidate points at once), each pass only over
the candidates the previous one kept.

Frames: the grasp frame of :mod:`acevis.core.grasp` (+z approach, +y closing axis, origin
between the finger pads, fingertips at ``+tip_offset``); results are in the world frame.

Unobserved space (``unobserved = "penalize"``, the default; :func:`unobserved_classes`). From a
single view the thin wedges beside an object, exactly where a finger of a top-down grasp goes,
are never seen; counting them as occupied (``unobserved = "occupied"``, the old rule) rejects
nearly every single-view grasp. Unobserved voxels are split by what the observations around them
say:

* *shadow*: an observed free voxel within ``deep_unobserved`` (1.5 cm): free for the tests;
* *hidden*: farther from observed free space, and within ``hidden_distance`` (3 cm) of an
  observed occupied voxel or under one in its column (world z): inside an object or right behind
  a seen surface, an obstacle like observed occupied space;
* *remote*: the rest, far from anything seen (outside the views, e.g. above the scene at the edge
  of a close-up top view, where the 20 cm palm often reaches): free for the tests.

The unobserved share ``u`` of the fingers and their closing path lowers the score instead.

Fields sampled from the TSDF (task frame, trilinear):

* ``S`` = tsdf where observed, -1 at obstacles among the unobserved voxels, +0.25 at the others
  ('penalize'; -1 at every unobserved voxel with 'occupied'): ``S < 0`` is "an obstacle".
  ``S * trunc`` approximates the distance to the nearest surface (along the camera rays).
* ``O`` = share of observed voxels around a point, in [0, 1].
* ``grad S`` (central differences): the outward surface normal at contacts.

Pipeline per call (:meth:`AntipodalDetector.detect`; :meth:`AntipodalDetector.score` runs stages
2-5 on given poses). One function per stage over :class:`Candidates` (module ``stages`` unless
noted); :meth:`AntipodalDetector.detect_with_counts` also returns how many candidates each stage
kept (:class:`StageCounts`):

1. Candidates (``sampling.sample_candidates``): centres near the observed target surface
   (voxels with tsdf <= 0 in the bbox, moved a random distance inward along the normal) plus
   uniform ones in the bbox; approach directions top-down, tilted on the upper hemisphere, and
   along the latest view; in-plane angles in [0, pi) (half-turn symmetry), half of them aligned
   with the local surface normal.
2. Closing line through the centre (``closing_line``): the centre must be inside the object;
   the two contacts are where the line leaves it on either side; both must lie on *observed*
   surface (share of observed voxels >= ``min_observed``) and inside the target bbox grown by
   ``bbox_margin``. The grasp is re-centred midway between the contacts (the Panda's fingers
   close symmetrically).
3. Collision (``collision``): fingers opened to ``max_width`` and the palm, sampled on a grid
   of points, must keep ``min_clearance`` from every obstacle.
4. Closing sweep (``closing_sweep``): lines across the finger pads (``pad_x`` x ``pad_z``)
   must meet no obstacle before the object's contacts on the central line; the pad lines near
   the centre that touch the object there form the contact patch; contact normals are averaged
   over the patch, and the faces' tilt across the pad is read from where the lines meet them
   (theta is the worse of the two: the TSDF rounds a box's corners, so averaged normals alone
   can look antipodal there).
5. Score (``score``): a product of factors ``1 - w (1 - m)`` over the measures m in [0, 1]
   (antipodality ``1 - (theta / cone)^4``; patch = share of the pad lines near the centre touching the object;
   clearance = min distance of the opened gripper to an obstacle over ``clearance_scale``;
   observed-ness of the contacts), a side-approach factor for near-horizontal approaches, and
   ``(1 - u) ** unobserved_penalty``. The weights are calibrated on SAPIEN packed scenes (arm
   execution): over 120 evaluation episodes, executed grasps with q >= 0.9 succeeded 98-100 %
   (docs/history/detector-calibration-2026-12.md). Width = central contact distance + ``width_margin``,
   clipped to [0, ``max_width``].

Known bias: a projective TSDF fused from views all around bleeds thin objects' faces outward by
a few millimetres (voxels just outside a face are also seen *through* the object within the
truncation band, and those negative observations pull the average down), so widths come out
~2-5 mm per side wider than the object on a 7.5 mm grid. The same band marks a few millimetres
of a single view's shadow behind an object's top edge as occupied.
"""

from __future__ import annotations

from acevis.core.antipodal.candidates import Candidates, Scores, StageCounts, Sweep
from acevis.core.antipodal.config import GeometricDetectorConfig
from acevis.core.antipodal.detector import AntipodalDetector, Detection
from acevis.core.antipodal.fields import SHALLOW_UNOBSERVED_TSDF, Fields, build_fields, unobserved_classes
from acevis.core.antipodal.sampling import approach_directions

__all__ = [
    "SHALLOW_UNOBSERVED_TSDF", "AntipodalDetector", "Candidates", "Detection", "Fields", "GeometricDetectorConfig",
    "Scores", "StageCounts", "Sweep", "approach_directions", "build_fields", "unobserved_classes",
]
