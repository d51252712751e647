"""Rerun archetypes of an episode, per entity path (the tree in :mod:`acevis.record.layout`): pure
builders for :class:`~acevis.record.RerunSink`, which only sets the time and logs what they return.

``start_entries`` / ``step_entries`` / ``end_entries`` give :data:`Entry` tuples in logging order;
``recording_name`` and ``*_properties`` what the sink sends as recording properties.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np
from numpy.typing import NDArray

from acevis.core.geometry import CameraIntrinsics, vertex_normals
from acevis.core.records import EpisodeEnd, EpisodeStart, StepRecord
from acevis.record import layout as L
from acevis.record.draw import gripper_segments
from acevis.record.encoding.common import (
    depth_to_mm,
    encode_depth_png,
    surface_mesh,
    surface_points,
)
from acevis.record.palette import (
    BEST_GRASP_RGB,
    CHOSEN_RGB,
    OBJECT_RGB,
    TARGET_RGB,
    TSDF_SURFACE_RGB,
    outcome_color,
    quality_colors,
    quality_map_rgba,
    rgba,
    score_colors,
)

Entry = tuple[str, list[Any], bool]
"""``(entity path, archetypes, static)``."""

CANDIDATE = "{i}"
"""Placeholder for the candidate index in a :data:`DIGEST_PARTS` entity."""

DEPTH_FORMATS = ("png", "u16", "f32")
"""How the observed depth is logged: 16-bit PNG of millimetres (``EncodedDepthImage``), raw uint16
millimetres or raw float32 metres (``DepthImage``)."""


def default_blueprint(n_candidates: int = 0) -> Any:
    """3D scene | (real depth, imagined depth, quality map of the chosen view), the candidate panel
    (one tab per candidate ``0..n_candidates-1``: its imagined depth and quality map, so the steps
    can be stepped through candidate by candidate), over time series of the best grasp quality, the
    view scores and the stage timings.

    In 3D each candidate's quality map is drawn in its frustum (an image under its Pinhole); the
    candidates' imagined depths are left out there (33 back-projected clouds would hide the TSDF
    surface; the chosen view's is drawn) and shown in the candidate panel."""
    import rerun.blueprint as rrb

    right: list[Any] = [
        rrb.Horizontal(
            rrb.Spatial2DView(origin=L.RR_CAMERA, contents=L.RR_CAMERA_DEPTH, name="real depth"),
            rrb.Spatial2DView(origin=L.RR_CHOSEN, contents=L.RR_CHOSEN_DEPTH, name="imagined depth (chosen view)"),
            rrb.Spatial2DView(origin=L.RR_CHOSEN, contents=L.RR_CHOSEN_QUALITY, name="quality map (chosen view)"),
        )
    ]
    if n_candidates:
        right.append(rrb.Tabs(*(candidate_panel(i) for i in range(n_candidates)), name="candidates"))
    right += [
        rrb.TimeSeriesView(origin=L.RR_METRICS, name="best grasp quality", contents=[L.RR_BEST_QUALITY]),
        rrb.TimeSeriesView(origin=L.RR_METRICS, name="view scores (max, chosen, every candidate)",
                           contents=[L.RR_MAX_SCORE, L.RR_CHOSEN_SCORE, L.RR_SCORES]),
        rrb.TimeSeriesView(origin=L.RR_TIMINGS, name="stage timings (s)"),
    ]
    scene = [f"+ {L.RR_WORLD}/**", f"- {L.RR_CHOSEN_QUALITY}", *(f"- {L.rr_candidate_depth(i)}" for i in range(n_candidates))]
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(origin=L.RR_WORLD, name="scene", contents=scene),
            rrb.Vertical(*right, row_shares=[2, 2, 1, 1, 1] if n_candidates else [2, 1, 1, 1]),
            column_shares=[3, 2],
        ),
        collapse_panels=False,
    )


def candidate_panel(i: int) -> Any:
    """The tab of candidate ``i`` in the candidate panel: its imagined depth | its quality map."""
    import rerun.blueprint as rrb

    c = L.rr_candidate(i)
    return rrb.Horizontal(
        rrb.Spatial2DView(origin=c, contents=L.rr_candidate_depth(i), name=f"candidate {i}: imagined depth"),
        rrb.Spatial2DView(origin=c, contents=L.rr_candidate_quality(i), name=f"candidate {i}: quality map"),
        name=f"candidate {i}",
    )


# --- episode start and end -----------------------------------------------------------------------

def recording_name(msg: EpisodeStart) -> str:
    return f"{msg.policy} seed {msg.setup.seed} ({msg.source})"


def start_properties(msg: EpisodeStart) -> Any:
    """The ``episode`` recording property: ids, policy, source, seed, provenance, config."""
    import rerun as rr

    return rr.AnyValues(
        episode_id=msg.episode_id, policy=msg.policy, source=msg.source, seed=int(msg.setup.seed),
        checkpoint_hash=msg.checkpoint_hash, git_commit=msg.git_commit,
        config=json.dumps(msg.config, default=repr), versions=json.dumps(msg.versions, default=repr),
    )


def start_entries(msg: EpisodeStart) -> list[Entry]:
    """Static entities: view coordinates, the base, the scene's meshes, the target bbox, the episode
    text and the styles of the metric series."""
    import rerun as rr

    s = msg.setup
    out: list[Entry] = [
        (L.RR_WORLD, [rr.ViewCoordinates.RIGHT_HAND_Z_UP], True),
        (L.RR_BASE, [_transform(s.T_world_base), rr.TransformAxes3D(0.1)], True),
    ]
    for o in s.scene:
        v, f = np.asarray(o.vertices, np.float32), np.asarray(o.faces, np.int32)
        if len(v) == 0:
            continue
        path = L.rr_scene_object(o.name)
        out.append((path, [_transform(o.T_world_obj)], True))
        out.append((f"{path}/mesh", [rr.Mesh3D(vertex_positions=v, triangle_indices=f, vertex_normals=vertex_normals(v, f),
                                                albedo_factor=rgba(TARGET_RGB if o.is_target else OBJECT_RGB))], True))
    b = s.target_bbox
    out += [
        (L.RR_TARGET_BBOX, [rr.Boxes3D(mins=[b.lo], sizes=[b.size], colors=[rgba(TARGET_RGB)], labels=["target"],
                                       radii=0.001)], True),
        (L.RR_EPISODE, [rr.TextDocument(_episode_markdown(msg), media_type="text/markdown")], True),
        (L.RR_BEST_QUALITY, [rr.SeriesLines(names="best grasp quality", widths=2.0)], True),
        (L.RR_MAX_SCORE, [rr.SeriesLines(names="max candidate score")], True),
        (L.RR_CHOSEN_SCORE, [rr.SeriesLines(names="chosen view score")], True),
    ]
    return out


def end_entries(msg: EpisodeEnd) -> list[Entry]:
    """The executed grasp (coloured by its outcome) and the closing log line."""
    import rerun as rr

    out: list[Entry] = []
    g = msg.executed_grasp
    if g is not None:
        seg = gripper_segments(g.pose[None], np.array([g.width]))[0]
        out.append((L.RR_EXECUTED, [rr.LineStrips3D(seg, colors=[rgba(outcome_color(msg.outcome.value))], radii=0.002,
                                                    labels=[f"executed: {msg.outcome.value}"]),
                                    rr.AnyValues(quality=float(g.quality), width=float(g.width))], False))
    out.append((L.RR_LOG, [rr.TextLog(
        f"episode end: {msg.outcome.value} after {msg.n_views} views ({msg.stop_reason.value}); planning "
        f"{msg.planning_time:.2f} s, total {msg.total_time:.2f} s",
        level="INFO" if msg.outcome.value == "success" else "WARN")], False))
    return out


def end_properties(msg: EpisodeEnd) -> Any:
    """The ``outcome`` recording property."""
    import rerun as rr

    return rr.AnyValues(outcome=msg.outcome.value, n_views=int(msg.n_views), stop_reason=msg.stop_reason.value,
                        planning_time=float(msg.planning_time), total_time=float(msg.total_time))


# --- one step ------------------------------------------------------------------------------------

def step_entries(r: StepRecord, depth_format: str = "png", tsdf_mesh: bool = True, tsdf_points: bool = False,
                 candidate_images: bool = True, n_previous_candidates: int = 0) -> list[Entry]:
    """Everything of one step: the observation (pose, pinhole, depth as ``depth_format``), the
    TSDF (bounds, surface mesh, near-surface points), grasps, candidates (with their imagined
    depth and quality map when ``candidate_images``; candidates beyond this step's count up to
    ``n_previous_candidates`` are cleared, as are the maps of a candidate that has none this
    step), the chosen view, the metrics and the step's digest (which covers the candidate maps)."""
    import rerun as rr

    obs = r.observation
    intr = obs.intrinsics
    part, payload = depth_payload(obs.depth, depth_format)
    png = payload.tobytes() if part == "depth_png" else None
    out: list[Entry] = [(L.RR_CAMERA, [_transform(obs.T_world_cam), _pinhole(intr, 0.05)], False),
                        (L.RR_CAMERA_DEPTH, [depth_archetype(obs.depth, depth_format, png)], False)]
    digest: dict[str, Any] = {part: payload, "best_quality": [float(r.best_quality)]}

    ts = r.tsdf
    out.append((L.RR_TSDF_BOUNDS, [rr.Boxes3D(mins=[ts.origin], sizes=[[ts.size] * 3], colors=[[120, 120, 120, 255]],
                                              radii=0.0005)], False))
    if tsdf_mesh:
        m = surface_mesh(ts)
        out.append((L.RR_TSDF_MESH, [rr.Mesh3D(vertex_positions=m.vertices, triangle_indices=m.faces,
                                               vertex_normals=m.normals, albedo_factor=rgba(TSDF_SURFACE_RGB))]
                    if len(m.faces) else [rr.Clear(recursive=False)], False))
        if len(m.faces):
            digest.update(mesh_vertices=np.asarray(m.vertices, np.float32), mesh_faces=np.asarray(m.faces, np.uint32))
    if tsdf_points:
        out.append((L.RR_TSDF_POINTS, [rr.Points3D(surface_points(ts), radii=0.5 * ts.voxel_size,
                                                   colors=[rgba(TSDF_SURFACE_RGB)])], False))

    g = r.grasps
    if len(g):
        seg = gripper_segments(g.poses, g.widths)  # (N, 4, 2, 3)
        cols = np.repeat(rgba(quality_colors(g.qualities)), seg.shape[1], axis=0)
        out.append((L.RR_GRASPS, [rr.LineStrips3D(seg.reshape(-1, 2, 3).astype(np.float32), colors=cols, radii=0.0006),
                                  rr.AnyValues(quality=g.qualities, width=g.widths)], False))
    else:
        out.append((L.RR_GRASPS, [rr.Clear(recursive=False)], False))
    if r.best_grasp is not None:
        b = r.best_grasp
        seg = gripper_segments(g.poses[b][None], g.widths[b:b + 1])[0]
        out.append((L.RR_BEST_GRASP, [rr.LineStrips3D(seg, colors=[rgba(BEST_GRASP_RGB)], radii=0.0015,
                                                      labels=[f"best q={g.qualities[b]:.3f}"], show_labels=False),
                                      rr.AnyValues(quality=float(g.qualities[b]), width=float(g.widths[b]), index=int(b))],
                    False))
    else:
        out.append((L.RR_BEST_GRASP, [rr.Clear(recursive=False)], False))

    out += _candidate_entries(r, intr, candidate_images, n_previous_candidates)
    if candidate_images:
        digest.update(candidate_digest_parts(r))
    out += _metric_entries(r)
    out.append(digest_entry(digest))
    return out


DIGEST_PARTS: dict[str, tuple[str, str, Any]] = {
    # part -> (entity, component, dtype of its values as read back)
    "depth_png": (L.RR_CAMERA_DEPTH, "EncodedDepthImage:blob", np.uint8),
    "depth_raw": (L.RR_CAMERA_DEPTH, "DepthImage:buffer", np.uint8),
    "mesh_vertices": (L.RR_TSDF_MESH, "Mesh3D:vertex_positions", np.float32),
    "mesh_faces": (L.RR_TSDF_MESH, "Mesh3D:triangle_indices", np.uint32),
    "best_quality": (L.RR_BEST_QUALITY, "Scalars:scalars", np.float64),
    # every candidate's (in index order, those with maps this step), concatenated
    "candidate_depth": (L.rr_candidate_depth(CANDIDATE), "DepthImage:buffer", np.uint8),
    "candidate_quality": (L.rr_candidate_quality(CANDIDATE), "values", np.float32),
}
"""What a step's digest covers, and where :mod:`acevis.record.rrd_reader` finds it again (an
entity with :data:`CANDIDATE` in it: the concatenation over candidate indices)."""


def candidate_digest_parts(r: StepRecord) -> dict[str, Any]:
    """The digest parts of the candidates' maps as logged (float32 depth bytes, quality values
    with NaN as one bit pattern), concatenated in candidate order; absent when no candidate has them."""
    depth = [np.frombuffer(np.asarray(c.imagined_depth, np.float32).tobytes(), np.uint8)
             for c in r.candidates if c.imagined_depth is not None]
    qual = [quality_values(c.quality_map) for c in r.candidates if c.quality_map is not None]
    out: dict[str, Any] = {}
    if depth:
        out["candidate_depth"] = np.concatenate(depth)
    if qual:
        out["candidate_quality"] = np.concatenate(qual)
    return out


def quality_values(qmap: NDArray[np.floating]) -> NDArray[np.float32]:
    """A quality map (h, w) as the exact ``values`` logged beside its image: h*w float32, row-major,
    every NaN the same quiet NaN (a NaN's sign and payload do not survive every reader)."""
    q = np.asarray(qmap, np.float32).ravel()
    return np.where(np.isnan(q), np.float32(np.nan), q).astype(np.float32)


def digest_of(parts: dict[str, Any]) -> str:
    """SHA-256 over ``parts`` (name -> array-like; each cast to its :data:`DIGEST_PARTS` dtype), in
    name order: the writer passes what it logs, the reader what it read back."""
    import hashlib

    h = hashlib.sha256()
    for name in sorted(parts):
        b = np.ascontiguousarray(np.asarray(parts[name], dtype=DIGEST_PARTS[name][2])).tobytes()
        h.update(f"{name}:{len(b)}:".encode())
        h.update(b)
    return h.hexdigest()


def digest_entry(parts: dict[str, Any]) -> Entry:
    import rerun as rr

    return (L.RR_STEP_DIGEST, [rr.AnyValues(sha256=digest_of(parts), covers=",".join(sorted(parts)))], False)


def depth_payload(depth: NDArray[np.floating], depth_format: str) -> tuple[str, Any]:
    """(digest part, the bytes or array the depth archetype of ``depth_format`` carries)."""
    if depth_format == "png":
        return "depth_png", np.frombuffer(encode_depth_png(depth), np.uint8)
    if depth_format == "u16":
        return "depth_raw", np.frombuffer(depth_to_mm(depth).tobytes(), np.uint8)
    if depth_format == "f32":
        return "depth_raw", np.frombuffer(np.asarray(depth).astype(np.float32).tobytes(), np.uint8)
    raise ValueError(f"depth_format must be one of {DEPTH_FORMATS}, got {depth_format!r}")


def depth_archetype(depth: NDArray[np.floating], depth_format: str, png: bytes | None = None) -> Any:
    """The observed depth (H, W) metres as logged: see :data:`DEPTH_FORMATS` (``png``: its encoding
    when already made)."""
    import rerun as rr

    if depth_format == "png":
        return rr.EncodedDepthImage(blob=png if png is not None else encode_depth_png(depth), media_type="image/png",
                                    meter=1000.0)
    if depth_format == "u16":
        return rr.DepthImage(depth_to_mm(depth), meter=1000.0)
    if depth_format == "f32":
        return rr.DepthImage(np.asarray(depth).astype(np.float32), meter=1.0)
    raise ValueError(f"depth_format must be one of {DEPTH_FORMATS}, got {depth_format!r}")


def _candidate_entries(r: StepRecord, intr: CameraIntrinsics, candidate_images: bool, n_previous: int) -> list[Entry]:
    import rerun as rr

    out: list[Entry] = []
    cands = r.candidates
    if cands:
        cols = rgba(score_colors(np.array([c.score for c in cands], np.float64), np.array([c.reachable for c in cands])))
    for i, c in enumerate(cands):
        ci = _image_intrinsics(intr, c.imagined_depth if c.imagined_depth is not None else c.quality_map)
        out.append((L.rr_candidate(i), [_transform(c.T_world_cam), _pinhole(ci, 0.04, color=cols[i], line_width=0.0008),
                                        rr.AnyValues(score=float(c.score), reachable=bool(c.reachable),
                                                     chosen=i == r.chosen)], False))
        if candidate_images:
            out += _imagined(L.rr_candidate_depth(i), L.rr_candidate_quality(i), c.imagined_depth, c.quality_map,
                             clear=i < n_previous, exact=True)
    for i in range(len(cands), n_previous):
        out.append((L.rr_candidate(i), [rr.Clear(recursive=True)], False))
    chosen = r.chosen_view
    if chosen is not None and r.chosen is not None:
        ci = _image_intrinsics(intr, chosen.imagined_depth)
        out.append((L.RR_CHOSEN, [_transform(chosen.T_world_cam), _pinhole(ci, 0.06, color=rgba(CHOSEN_RGB), line_width=0.003),
                                  rr.AnyValues(index=int(r.chosen), score=float(chosen.score))], False))
        out += _imagined(L.RR_CHOSEN_DEPTH, L.RR_CHOSEN_QUALITY, chosen.imagined_depth, chosen.quality_map)
    else:
        out.append((L.RR_CHOSEN, [rr.Clear(recursive=True)], False))
    return out


def _imagined(depth_path: str, quality_path: str, depth: NDArray[np.float32] | None,
              qmap: NDArray[np.float32] | None, clear: bool = False, exact: bool = False) -> list[Entry]:
    """A view's imagined depth (h, w) metres as a float32 DepthImage and its quality map (h, w) as
    the web app's RGBA colours with ``max_quality`` (and, ``exact``, the h*w float32 ``values``);
    a missing map is cleared when ``clear`` (an earlier step may have logged one there)."""
    import rerun as rr

    out: list[Entry] = []
    if depth is not None:
        out.append((depth_path, [rr.DepthImage(np.asarray(depth, np.float32), meter=1.0)], False))
    elif clear:
        out.append((depth_path, [rr.Clear(recursive=False)], False))
    if qmap is not None:
        top = float(np.nanmax(qmap)) if np.isfinite(qmap).any() else 0.0
        values = rr.AnyValues(max_quality=top, values=quality_values(qmap)) if exact else rr.AnyValues(max_quality=top)
        out.append((quality_path, [rr.Image(quality_map_rgba(qmap)), values], False))
    elif clear:
        out.append((quality_path, [rr.Clear(recursive=False)], False))
    return out


def _metric_entries(r: StepRecord) -> list[Entry]:
    import rerun as rr

    g, cands, chosen = r.grasps, r.candidates, r.chosen_view
    scores = np.array([c.score for c in cands], np.float64)
    out: list[Entry] = [(L.RR_BEST_QUALITY, [rr.Scalars(float(r.best_quality))], False),
                        (L.RR_N_GRASPS, [rr.Scalars(float(len(g)))], False)]
    if cands and np.isfinite(scores).any():
        out.append((L.RR_MAX_SCORE, [rr.Scalars(float(np.nanmax(scores)))], False))
    if chosen is not None:
        out.append((L.RR_CHOSEN_SCORE, [rr.Scalars(float(chosen.score))], False))
    if cands:  # one entity, one series per candidate index
        out.append((L.RR_SCORES, [rr.Scalars(scores), rr.SeriesLines(names=[f"candidate {i}" for i in range(len(cands))])],
                    False))
    for k, v in r.timings.items():
        out.append((L.rr_timing(k), [rr.Scalars(float(v))], False))
    out.append((L.RR_LOG, [rr.TextLog(
        f"step {r.step}: best quality {r.best_quality:.3f} over {len(g)} grasps; {len(cands)} candidates, "
        f"chosen {r.chosen}; {r.stop_reason.value}", level="INFO")], False))
    return out


# --- pieces --------------------------------------------------------------------------------------

def _transform(T: NDArray[np.floating]) -> Any:
    import rerun as rr

    T = np.asarray(T, np.float64)
    return rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3])


def _pinhole(intr: CameraIntrinsics, plane: float, **kw: Any) -> Any:
    import rerun as rr

    return rr.Pinhole(image_from_camera=intr.K, resolution=[intr.width, intr.height], image_plane_distance=plane, **kw)


def _image_intrinsics(intr: CameraIntrinsics, img: NDArray[np.floating] | None) -> CameraIntrinsics:
    if img is None:
        return intr
    h, w = np.shape(img)[:2]
    return intr if (w, h) == (intr.width, intr.height) else intr.scaled(w, h)


def _episode_markdown(msg: EpisodeStart) -> str:
    s = msg.setup
    lines = [
        f"# Episode {msg.episode_id}",
        f"- policy: **{msg.policy}**, source: {msg.source}, seed: {s.seed}",
        f"- target bbox: {[round(v, 4) for v in s.target_bbox.to_list()]}",
        f"- camera: {s.intrinsics.width}x{s.intrinsics.height}, fx {s.intrinsics.fx:.1f}",
        f"- checkpoint: `{msg.checkpoint_hash or '-'}`, git: `{msg.git_commit or '-'}`",
        "", "## config", "```json", json.dumps(msg.config, indent=2, default=repr), "```",
        "", "## versions", "```json", json.dumps(msg.versions, indent=2, default=repr), "```",
    ]
    return "\n".join(lines)
