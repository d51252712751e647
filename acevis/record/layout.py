"""Names shared by the writers and readers: MCAP topics and frames, Rerun entity paths, timelines.

MCAP (``episode.mcap``), Foxglove protobuf schemas unless noted; all messages of step ``i`` are
logged at ``log_time = (i + 1) * step_period`` (one step per second by default, so Foxglove and
Rerun play an episode back step by step); header timestamps carry the source's clock
(``Observation.stamp``: sim time or bag time)::

    /tf                      FrameTransform  world->base, world->camera, world->task,
                                             world->candidate_<i>, world->chosen
    /camera/calibration      CameraCalibration (frame camera)
    /camera/depth            RawImage 32FC1 metres (frame camera), exact float32
    /chosen/calibration      CameraCalibration of the imagined images (frame chosen)
    /chosen/imagined_depth   RawImage 32FC1 metres, the chosen candidate's imagined depth
    /chosen/quality_map      RawImage 32FC1 in [0, 1] (NaN: no grasp projects there)
    /world/tsdf              VoxelGrid (frame task), fields tsdf, weight float32, exact
    /world/tsdf/surface      PointCloud (frame world) of near-surface voxel centres
    /world/scene             SceneUpdate: object meshes, target bbox (at start)
    /world/grasps            SceneUpdate: grippers coloured by quality, the best one highlighted
    /world/candidates        SceneUpdate: candidate frustums coloured by score, chosen highlighted
    /world/executed_grasp    SceneUpdate (at end)
    /metrics                 acevis.StepSummary (plots: best quality, scores, timings)
    /acevis/episode_start    acevis.Record: the EpisodeStart, exact
    /acevis/step             acevis.Record: the StepRecord (depth and TSDF by reference), exact
    /acevis/episode_end      acevis.Record: the EpisodeEnd, exact
    metadata "acevis"        config, seed, versions, checkpoint hash, git commit, ...
    metadata "acevis.end"    outcome, views, stop reason, times (when the episode finished)

Rerun (``episode.rrd``), timelines ``step`` (sequence) and ``sim_time`` (duration, seconds)::

    /world                       view coordinates (right-handed, z up)
    /world/scene/<name>          Mesh3D of each object (target in orange), static
    /world/target_bbox           Boxes3D, static
    /world/base                  Transform3D + axes
    /world/tsdf/mesh             Mesh3D of the TSDF zero level set
    /world/tsdf/bounds           Boxes3D of the TSDF cube
    /world/camera                Transform3D + Pinhole of the observation
    /world/camera/depth          depth image (PNG uint16 mm by default)
    /world/candidates/<i>        Transform3D + Pinhole coloured by score; AnyValues score, reachable
    /world/candidates/<i>/imagined_depth   DepthImage float32 metres (h, w), exact, every step
    /world/candidates/<i>/quality_map      Image RGBA (h, w, 4) as the web app colours it (NaN:
                                 transparent) + AnyValues max_quality, values (h*w float32, exact)
    /world/chosen                the chosen candidate (highlighted frustum)
    /world/chosen/imagined_depth, /world/chosen/quality_map
    /world/grasps                LineStrips3D grippers coloured by quality; AnyValues quality, width
    /world/grasps/best           the best grasp, highlighted
    /world/executed_grasp        the executed grasp (at the end)
    /metrics/best_quality, /metrics/max_score, /metrics/chosen_score, /metrics/n_grasps,
    /metrics/scores (one series per candidate), /metrics/timings/<stage>     Scalars
    /episode                     TextDocument (config, provenance), /episode/log TextLog per step
"""

from __future__ import annotations

TOPIC_TF = "/tf"
TOPIC_CALIB = "/camera/calibration"
TOPIC_DEPTH = "/camera/depth"
TOPIC_CHOSEN_CALIB = "/chosen/calibration"
TOPIC_CHOSEN_DEPTH = "/chosen/imagined_depth"
TOPIC_CHOSEN_QUALITY = "/chosen/quality_map"
TOPIC_TSDF = "/world/tsdf"
TOPIC_SURFACE = "/world/tsdf/surface"
TOPIC_SCENE = "/world/scene"
TOPIC_GRASPS = "/world/grasps"
TOPIC_CANDIDATES = "/world/candidates"
TOPIC_EXECUTED = "/world/executed_grasp"
TOPIC_METRICS = "/metrics"
TOPIC_START = "/acevis/episode_start"
TOPIC_STEP = "/acevis/step"
TOPIC_END = "/acevis/episode_end"

FRAME_WORLD = "world"
FRAME_BASE = "base"
FRAME_CAMERA = "camera"
FRAME_TASK = "task"
FRAME_CHOSEN = "chosen"


def frame_candidate(i: int) -> str:
    return f"candidate_{i}"


METADATA_START = "acevis"
METADATA_END = "acevis.end"

STEP_PERIOD_NS = 1_000_000_000
"""Default spacing of steps on the MCAP log-time axis."""

RR_TIMELINE_STEP = "step"
RR_TIMELINE_SIM = "sim_time"

# Rerun entity paths (the tree in the module docstring), written by RerunSink, read by rrd_reader
RR_WORLD = "/world"
RR_BASE = "/world/base"
RR_SCENE = "/world/scene"
RR_TARGET_BBOX = "/world/target_bbox"
RR_TSDF_BOUNDS = "/world/tsdf/bounds"
RR_TSDF_MESH = "/world/tsdf/mesh"
RR_TSDF_POINTS = "/world/tsdf/points"
RR_CAMERA = "/world/camera"
RR_CAMERA_DEPTH = "/world/camera/depth"
RR_CANDIDATES = "/world/candidates"
RR_CHOSEN = "/world/chosen"
RR_CHOSEN_DEPTH = "/world/chosen/imagined_depth"  # RR_CHOSEN / RR_IMAGINED_DEPTH
RR_CHOSEN_QUALITY = "/world/chosen/quality_map"  # RR_CHOSEN / RR_QUALITY_MAP
RR_GRASPS = "/world/grasps"
RR_BEST_GRASP = "/world/grasps/best"
RR_EXECUTED = "/world/executed_grasp"
RR_METRICS = "/metrics"
RR_BEST_QUALITY = "/metrics/best_quality"
RR_MAX_SCORE = "/metrics/max_score"
RR_CHOSEN_SCORE = "/metrics/chosen_score"
RR_N_GRASPS = "/metrics/n_grasps"
RR_SCORES = "/metrics/scores"
RR_TIMINGS = "/metrics/timings"
RR_EPISODE = "/episode"
RR_LOG = "/episode/log"
RR_PROPERTIES = "/__properties"
"""Where Rerun keeps recording properties (``send_property(name, ...)`` -> ``/__properties/<name>``)."""
RR_STEP_DIGEST = "/episode/step_digest"
"""Per step: SHA-256 of what the step logged (its depth payload, TSDF mesh, best quality, every
candidate's imagined depth and quality values), which
:func:`acevis.record.rrd_reader.read_rrd` checks (Rerun's format has no checksums)."""


def rr_name(name: str) -> str:
    """``name`` as one entity-path part (letters, digits and ``-_.``; anything else ``_``)."""
    return "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in str(name)) or "_"


def rr_scene_object(name: str) -> str:
    """Entity of scene object ``name`` (its Transform3D; the Mesh3D is at ``<path>/mesh``)."""
    return f"{RR_SCENE}/{rr_name(name)}"


def rr_candidate(i: int | str) -> str:
    """Entity of candidate view ``i`` (Transform3D + Pinhole); ``"{i}"`` gives the pattern readers match."""
    return f"{RR_CANDIDATES}/{i}"


RR_IMAGINED_DEPTH = "imagined_depth"
RR_QUALITY_MAP = "quality_map"
"""Child entities of a view (candidate or chosen) holding its imagined depth and quality map."""


def rr_candidate_depth(i: int | str) -> str:
    """Entity of candidate ``i``'s imagined depth (a DepthImage under its Pinhole)."""
    return f"{rr_candidate(i)}/{RR_IMAGINED_DEPTH}"


def rr_candidate_quality(i: int | str) -> str:
    """Entity of candidate ``i``'s quality map (an RGBA Image under its Pinhole, exact values beside)."""
    return f"{rr_candidate(i)}/{RR_QUALITY_MAP}"


def rr_timing(stage: str) -> str:
    """Scalars entity of the timing of loop stage ``stage``."""
    return f"{RR_TIMINGS}/{rr_name(stage)}"
