"""Settings of the model-free antipodal detector (:class:`GeometricDetectorConfig`), one docstring
per field; the method is described in :mod:`acevis.core.antipodal`."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal


@dataclass
class GeometricDetectorConfig:
    """Model-free antipodal grasp detector on the TSDF."""

    num_candidates: int = 4096
    """Grasp candidates sampled per call."""
    surface_fraction: float = 0.75
    """Share of candidate centres drawn near the observed target surface (the rest uniform in the bbox)."""
    max_inward_offset: float = 0.025
    """Surface centres move inward along the surface normal by a uniform distance up to this (metres)."""
    top_down_fraction: float = 0.3
    """Share of candidates approaching straight down."""
    view_fraction: float = 0.2
    """Share of candidates approaching along the latest view direction (when one is given and not pointing up)."""
    tilt_deg: tuple[float, ...] = (30.0, 60.0, 90.0)
    """Tilts of the other approach directions from straight down (degrees; 90 = horizontal)."""
    n_azimuth: int = 8
    """Azimuths per tilt (every 360 / n degrees)."""
    normal_aligned_fraction: float = 0.5
    """Share of surface candidates whose closing axis follows the surface normal (the rest: uniform angle)."""
    friction_cone_deg: float = 20.0
    """Half-angle of the friction cone: both contact normals must lie within it around the closing axis (degrees)."""
    line_step: float = 0.002
    """Spacing of the samples along closing lines (metres)."""
    unobserved: Literal["penalize", "occupied"] = "penalize"
    """How unobserved (weight-0) voxels count. 'occupied': every one is an obstacle (the old
    conservative rule: from one view the thin shadows beside an object, where a finger goes, reject
    nearly every grasp; measured on SAPIEN, 0 % success from the initial or the top view, all
    aborts). 'penalize': only *hidden* unobserved space (far from observed free space and inside or
    behind a seen surface, see :func:`unobserved_classes`) is an obstacle; the rest is free for the
    collision and closing tests and its share of the fingers' volume lowers the score
    (``unobserved_penalty``)."""
    deep_unobserved: float = 0.015
    """'penalize': unobserved voxels with an observed free voxel within this (metres) are shadows
    (never obstacles); the others are deep."""
    hidden_distance: float = 0.03
    """'penalize': deep unobserved voxels within this (metres) of an observed occupied voxel, or
    under one in their column, are obstacles (inside an object or right behind a seen surface);
    deep ones with no seen surface near or above them (outside the views) are not."""
    unobserved_penalty: float = 0.5
    """'penalize': score factor ``(1 - u) ** unobserved_penalty``, u = unobserved share of the opened
    fingers' volume and of their closing path (from the contacts out to the fingers), averaged
    (0: no penalty). On SAPIEN grasps with u in 0.03-0.14 still succeeded ~95 %."""
    min_clearance: float = 0.001
    """Fingers (opened to max width) and palm must stay this far from any obstacle: observed
    occupied space and unobserved space as ``unobserved`` says (metres)."""
    clearance_scale: float = 0.005
    """Clearance at which the clearance factor of the score reaches 1 (metres)."""
    contact_tolerance: float = 0.004
    """A pad line is in contact when it meets the object within this of the finger's stop (metres); a line
    that meets anything further out than the contact by more than this rejects the grasp (closing sweep)."""
    pad_x: tuple[float, ...] = (-0.007, 0.0, 0.007)
    """Offsets across the finger width of the closing-sweep lines (metres, grasp x)."""
    pad_z: tuple[float, ...] = (-0.03, -0.015, 0.0, 0.008)
    """Offsets along the approach of the closing-sweep lines (metres, grasp z; fingertips at +tip_offset)."""
    patch_depth: float = 0.015
    """Sweep lines at z >= -patch_depth form the contact patch (the score's patch factor is the share in contact)."""
    min_observed: float = 0.5
    """Share of observed voxels a contact needs (below: rejected); the observed-ness factor rises from here to 1."""
    bbox_margin: float = 0.015
    """Both contacts must lie in the target bbox grown by this (metres): a grasp that closes across the
    target and a neighbour is not a grasp on the target."""
    min_width: float = 0.004
    """Thinnest object part to grasp (contact distance, metres)."""
    width_margin: float = 0.01
    """Added to the contact distance for the reported opening width (metres)."""
    antipodality_weight: float = 0.2
    """Score factor ``1 - w (1 - antipodality)``, antipodality = ``1 - (theta / cone)^4`` (theta: the
    worse angle between a contact normal, or the face's tilt across the pad, and the closing axis;
    theta beyond the cone is rejected). w = 1: the factor falls to 0 at the cone's edge; on SAPIEN
    (friction 0.8, a 39 deg cone) grasps with antipodality < 0.4 still succeeded ~98 %.
    Calibrated values of all score weights: docs/history/detector-calibration-2026-12.md."""
    patch_weight: float = 0.05
    """Score factor ``1 - w (1 - patch)``, patch = share of the pad lines near the centre touching
    observed surface at the contact (single views: typically 0.5-0.7; on SAPIEN it hardly changed
    the outcome)."""
    clearance_weight: float = 0.1
    """Score factor ``1 - w (1 - min(1, clearance / clearance_scale))``."""
    observed_weight: float = 0.25
    """Score factor ``1 - w (1 - observed)``, observed = how far the contacts' share of observed voxels
    is above ``min_observed`` (0 there, 1 fully observed); weakly observed contacts are where the
    fingers closed on nothing on SAPIEN."""
    side_approach_from_deg: float = 60.0
    """Approaches tilted more than this from straight down (degrees) ramp the side-approach factor down."""
    side_approach_weight: float = 0.5
    """Score factor ``1 - w * clip((tilt - from) / (90 - from), 0, 1)``: horizontal approaches failed
    ~half the time on SAPIEN before the gripper arrived (the arm behind the hand meets the table or
    a neighbour at the pre-grasp pose, which this gripper-only model does not see)."""
    max_grasps: int = 0
    """Return at most this many grasps, best first (0: all that pass)."""
