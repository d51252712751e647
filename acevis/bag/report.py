"""What a recorded session offers before a run: the report of ``acevis inspect-bag``.

:func:`inspect_bag` loads the bag as :class:`~acevis.bag.source.BagSource` would
(:func:`acevis.bag.session.load_session`: same topics, frames and time tolerance) and
returns a JSON-ready dict:

* ``storage``, ``files``, ``size_bytes``, ``topics`` (name, type, count);
* ``depth``: the topic read (and whether it was found as ``<topic>/compressedDepth``), its
  encodings with counts, the image size, and a decoded sample (median depth m, valid fraction);
* ``tf``: the frame tree (every parent -> child edge, static or moving, samples and time span),
  base and camera frame, the tolerance;
* ``frames``: depth frames in the bag, usable (posed within the tolerance), skipped, and how
  many distinct views remain after BagSource drops near-duplicates; ``time_span`` of the usable
  ones (s since the bag's first message);
* ``views``: the camera positions around the target centre (``--bbox``, else the bbox stored in
  the bag, else a centre estimated from the sampled depth): polar angle from the base frame's +z,
  azimuth (the arc they cover), distance, and how many views see the centre;
* ``picked`` (``--depth-topic``/``--info-topic`` -> topic read in place of an unrecorded
  default, see :func:`acevis.bag.session.pick_topics`) and ``picked_note`` (one line);
* ``missing`` (blocking: the run would fail or see nothing) and ``warnings``; ``can_serve``;
  ``command``: the ``acevis run`` command line that replays the session with what this report
  used (its topic, frame, tolerance and bbox flags), None when it cannot serve.
"""

from __future__ import annotations

import shlex
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from acevis.bag.session import (
    TF_TOLERANCE_S,
    BagSession,
    Finding,
    frames_seeing,
    load_session,
    select_moving,
)
from acevis.bag.writer import BagTopics
from acevis.core.geometry import Bbox


def view_spread(T_base_cam: NDArray[np.float64], centre: NDArray[np.floating]) -> dict[str, Any]:
    """Camera positions of ``T_base_cam`` (K, 4, 4) seen from ``centre`` (3,), base frame.

    ``polar_deg`` [min, max]: angle of (camera - centre) from +z (0 = straight above);
    ``azimuth_deg`` [start, end]: the smallest arc (counter-clockwise about +z, from +x) holding
    every camera more than 1 deg off the vertical (a view from straight above has no azimuth),
    ``azimuth_span_deg`` its width (None when no camera is off the vertical); ``distance_m``
    [min, max]."""
    v = np.asarray(T_base_cam, np.float64).reshape(-1, 4, 4)[:, :3, 3] - np.asarray(centre, np.float64)
    dist = np.linalg.norm(v, axis=1)
    polar = np.degrees(np.arccos(np.clip(v[:, 2] / np.maximum(dist, 1e-12), -1.0, 1.0)))
    out: dict[str, Any] = {
        "polar_deg": [round(float(polar.min()), 1), round(float(polar.max()), 1)],
        "azimuth_deg": None,
        "azimuth_span_deg": None,
        "distance_m": [round(float(dist.min()), 3), round(float(dist.max()), 3)],
    }
    side = (polar > 1.0) & (polar < 179.0)
    if side.any():
        az = np.sort(np.degrees(np.arctan2(v[side, 1], v[side, 0])))
        gaps = np.diff(np.append(az, az[0] + 360.0))  # the gap after each sorted azimuth; the last one wraps
        k = int(np.argmax(gaps))
        out["azimuth_deg"] = [round(float(az[(k + 1) % len(az)]), 1), round(float(az[k]), 1)]
        out["azimuth_span_deg"] = round(float(360.0 - gaps[k]), 1) if len(az) > 1 else 0.0
    return out


def _depth_sample(s: BagSession, n: int) -> tuple[dict[str, Any], NDArray[np.float64] | None, list[Finding]]:
    """Decode up to ``n`` usable frames evenly spread: stats, the point each looks at (median depth
    of the central third of the image along the optical axis, base frame) and problems."""
    idx = [
        s.posed[i]
        for i in np.unique(np.linspace(0, len(s.posed) - 1, min(n, len(s.posed))).round().astype(int))
    ]
    pose_of = {i: k for k, i in enumerate(s.posed)}
    meds, valid, points, found = [], [], [], []
    for i in idx:
        try:
            d = s.depth_m(i)
        except ValueError as e:
            found.append(Finding("depth_decode", str(e)))
            break
        h, w = d.shape
        ok = d > 0
        valid.append(float(ok.mean()))
        if ok.any():
            meds.append(float(np.median(d[ok])))
        c = d[h // 3 : 2 * h // 3, w // 3 : 2 * w // 3]
        if (c > 0).any():
            T = s.poses[pose_of[i]]
            points.append(T[:3, 3] + T[:3, 2] * float(np.median(c[c > 0])))
    stats: dict[str, Any] = {
        "frames": len(valid),
        "median_depth_m": round(float(np.median(meds)), 4) if meds else None,
        "valid_fraction": round(float(np.mean(valid)), 3) if valid else None,
    }
    med = stats["median_depth_m"]
    if med is not None and not 0.05 <= med <= 10.0:
        found.append(
            Finding(
                "depth_scale",
                f"{s.path}: median depth {med:.3f} m is implausible for a wrist or "
                "tabletop camera (millimetres read as metres, or a wrong depth scale?)",
                False,
            )
        )
    centre = np.median(np.stack(points), axis=0) if points else None
    return stats, centre, found


def inspect_bag(
    path: str | Path,
    topics: BagTopics | None = None,
    *,
    bbox: Bbox | None = None,
    tf_tolerance_s: float = TF_TOLERANCE_S,
    min_translation: float = 0.01,
    min_rotation_deg: float = 5.0,
    sample_frames: int = 8,
) -> dict[str, Any]:
    """The report described in the module docstring, for the bag at ``path`` (bbox in the base frame)."""
    s = load_session(path, topics or BagTopics(), tf_tolerance_s=tf_tolerance_s)
    tp = s.topics  # with the picked topics, if any
    bag = s.contents
    findings = list(s.findings)
    rep: dict[str, Any] = {
        "path": str(path),
        "storage": bag.storage,
        "files": [str(f) for f in bag.files],
        "size_bytes": bag.size_bytes,
        "truncated": bag.truncated,
        "problem": bag.problem,
        "topics": [
            {"name": t, "type": ty, "count": bag.counts.get(t)} for t, ty in sorted(bag.topics.items())
        ],
    }
    rep["depth"] = (
        None
        if s.depth is None
        else {
            "requested": tp.depth_topic,
            "topic": s.depth.topic,
            "type": s.depth.msgtype,
            "found_compressed": bool(s.depth.note),
            "note": s.depth.note,
            "encodings": dict(s.encodings),
            "messages": len(s.images),
            "width": s.intrinsics.width if s.intrinsics else None,
            "height": s.intrinsics.height if s.intrinsics else None,
        }
    )
    rep["camera_info"] = None if s.intrinsics is None else {"topic": tp.info_topic, **s.intrinsics.to_dict()}
    try:
        edges = s.tf.tree()
    except Exception as e:  # a loop in TF
        edges = []
        findings.append(Finding("tf_tree", f"{s.path}: {e}"))
    t0 = s.t0_ns
    rep["tf"] = {
        "frames": sorted(s.tf.frames),
        "base_frame": s.base_frame or tp.base_frame.lstrip("/"),
        "camera_frame": s.camera_frame or tp.camera_frame.lstrip("/"),
        "tolerance_s": float(tf_tolerance_s),
        "edges": [
            {
                "parent": p,
                "child": c,
                "static": st,
                "samples": n,
                "first_s": None if st else round((a - t0) * 1e-9, 3),
                "last_s": None if st else round((b - t0) * 1e-9, 3),
            }
            for p, c, st, n, a, b in edges
        ],
    }
    kept = select_moving(s.poses, min_translation, np.deg2rad(min_rotation_deg)) if len(s.posed) else []
    rep["frames"] = {
        "depth_messages": len(s.images),
        "usable": len(s.posed),
        "skipped_no_tf": len(s.skipped),
        "distinct_views": len(kept),
        "distinct_rule": f"moved >= {min_translation * 100:g} cm or turned >= {min_rotation_deg:g} deg",
    }
    st = s.stamps[s.posed] if s.posed else np.zeros(0, np.int64)
    rep["time_span"] = (
        None
        if not len(st)
        else {
            "first_s": round((int(st.min()) - t0) * 1e-9, 3),
            "last_s": round((int(st.max()) - t0) * 1e-9, 3),
            "duration_s": round((int(st.max()) - int(st.min())) * 1e-9, 3),
        }
    )
    md = bag.metadata.get("acevis", {}).get("target_bbox")
    box, src = (
        (bbox, "--bbox") if bbox is not None else ((Bbox.parse(md), "bag metadata") if md else (None, ""))
    )
    if box is None:
        findings.append(
            Finding(
                "bbox",
                f"{s.path}: no target bbox: the bag stores none; pass --bbox "
                f"x0,y0,z0,x1,y1,z1 (metres, in {tp.base_frame})",
            )
        )
    rep["depth_sample"], rep["views"] = None, None
    if s.posed and s.intrinsics is not None:
        stats, est, found = _depth_sample(s, sample_frames)
        rep["depth_sample"] = stats
        findings += found
        centre = box.center if box is not None else est
        if centre is not None:
            seeing = frames_seeing(s.poses, s.intrinsics, centre)
            rep["views"] = {
                "centre": [round(float(x), 4) for x in centre],
                "centre_from": src or "estimated from the depth at the image centres",
                "bbox": box.to_list() if box is not None else None,
                **view_spread(s.poses, centre),
                "seeing_centre": int(seeing.sum()),
            }
            if box is not None and not seeing.any():
                findings.append(
                    Finding(
                        "unseen",
                        f"{s.path}: the target bbox centre {rep['views']['centre']} (in "
                        f"{tp.base_frame}) is outside every one of the {len(s.posed)} usable "
                        "views: a wrong bbox, or a bbox in another frame?",
                    )
                )
    rep["picked"], rep["picked_note"] = dict(s.picked), s.pick_note
    rep["missing"] = [f.message for f in findings if f.blocking]
    rep["warnings"] = [f.message for f in findings if not f.blocking]
    rep["can_serve"] = not rep["missing"]
    rep["command"] = (
        run_command(path, tp, bbox if bbox is not None else (None if md else False), tf_tolerance_s)
        if rep["can_serve"]
        else None
    )
    return rep


def run_command(
    path: str | Path, topics: BagTopics, bbox: Bbox | None | bool, tf_tolerance_s: float = TF_TOLERANCE_S
) -> str:
    """``acevis run --source bag:PATH`` with the flags that read the session as ``topics`` say:
    each topic or frame that differs from its :class:`BagTopics` default, ``--tf-tolerance``
    when not the default, ``--bbox`` (bbox in the base frame; None: the bag stores one, False:
    none known, a placeholder is printed)."""
    default = BagTopics()
    words = ["acevis", "run", "--source", "bag:" + str(path)]
    for flag, name in (
        ("--depth-topic", "depth_topic"),
        ("--info-topic", "info_topic"),
        ("--camera-frame", "camera_frame"),
        ("--base-frame", "base_frame"),
    ):
        value = getattr(topics, name)
        if value != getattr(default, name) or (name == "camera_frame" and topics.camera_frame_required):
            words += [flag, value]
    if float(tf_tolerance_s) != TF_TOLERANCE_S:
        words += ["--tf-tolerance", f"{float(tf_tolerance_s):g}"]
    cmd = " ".join(shlex.quote(w) for w in words)
    if isinstance(bbox, Bbox):
        cmd += " --bbox " + ",".join(f"{float(x):g}" for x in bbox.to_list())
    elif bbox is False:
        cmd += " --bbox x0,y0,z0,x1,y1,z1"
    return cmd


def _mb(n: int) -> str:
    return f"{n / 1e6:.1f} MB" if n >= 1e5 else f"{n / 1e3:.0f} kB"


def format_report(rep: dict[str, Any]) -> str:
    """The report as aligned text lines (what ``acevis inspect-bag`` prints)."""
    out = [
        f"bag       {rep['path']}: rosbag2 {rep['storage']}, {len(rep['files'])} file(s), {_mb(rep['size_bytes'])}"
        + (" (TRUNCATED)" if rep["truncated"] else "")
    ]
    w = max((len(t["name"]) for t in rep["topics"]), default=0)
    for k, t in enumerate(rep["topics"]):
        n = "?" if t["count"] is None else str(t["count"])
        out.append(f"{'topics' if k == 0 else '':10}{t['name']:<{w}}  {t['type']:<32} {n:>6}")
    if rep.get("picked_note"):
        out.append(f"{'':10}{rep['picked_note']}")
    d = rep["depth"]
    if d is not None:
        enc = ", ".join(f"{n} x {e}" for e, n in d["encodings"].items())
        size = f", {d['width']}x{d['height']}" if d["width"] else ""
        found = f" (found for {d['requested']})" if d["found_compressed"] else ""
        sample = rep.get("depth_sample") or {}
        dec = (
            (
                f"; {sample['frames']} decoded: median {sample['median_depth_m']} m, "
                f"{100 * sample['valid_fraction']:.0f} % valid"
            )
            if sample.get("frames")
            else ""
        )
        out.append(f"depth     {d['topic']}{found}: {enc}{size}{dec}")
    c = rep["camera_info"]
    if c is not None:
        out.append(
            f"camera    {c['width']}x{c['height']}, fx {c['fx']:.1f} fy {c['fy']:.1f} cx {c['cx']:.1f} "
            f"cy {c['cy']:.1f}"
        )
    tf = rep["tf"]
    kids: dict[str, list[dict[str, Any]]] = {}
    for e in tf["edges"]:
        kids.setdefault(e["parent"], []).append(e)
    roots = sorted({e["parent"] for e in tf["edges"]} - {e["child"] for e in tf["edges"]})
    lines: list[str] = []

    def walk(frame: str, indent: str) -> None:
        for e in kids.get(frame, []):
            how = (
                "static"
                if e["static"]
                else f"{e['samples']} samples, {e['first_s']:.2f}..{e['last_s']:.2f} s"
            )
            lines.append(f"{indent}-> {e['child']}  ({how})")
            walk(e["child"], indent + "   ")

    for r in roots:
        lines.append(r)
        walk(r, "  ")
    for k, line in enumerate(lines or ["(no transforms)"]):
        out.append(f"{'tf tree' if k == 0 else '':10}{line}")
    f = rep["frames"]
    out.append(
        f"frames    {f['usable']} of {f['depth_messages']} depth frames have a camera pose ({tf['base_frame']} <- "
        f"{tf['camera_frame']} within {tf['tolerance_s']:g} s of their stamps); {f['distinct_views']} distinct "
        f"views ({f['distinct_rule']})"
    )
    if rep["time_span"]:
        ts = rep["time_span"]
        out.append(f"time      {ts['first_s']:.2f} .. {ts['last_s']:.2f} s ({ts['duration_s']:.2f} s)")
    v = rep["views"]
    if v is not None:
        az = (
            "no azimuth (all from above)"
            if v["azimuth_deg"] is None
            else f"azimuth {v['azimuth_deg'][0]:g}..{v['azimuth_deg'][1]:g} deg (span {v['azimuth_span_deg']:g})"
        )
        out.append(
            f"views     around {v['centre']} ({v['centre_from']}): polar {v['polar_deg'][0]:g}..{v['polar_deg'][1]:g}"
            f" deg, {az}, distance {v['distance_m'][0]:.3f}..{v['distance_m'][1]:.3f} m; {v['seeing_centre']} of "
            f"{rep['frames']['usable']} see it"
        )
    for k, m in enumerate(rep["warnings"]):
        out.append(f"{'warning' if k == 0 else '':10}{m}")
    if rep["missing"]:
        for k, m in enumerate(rep["missing"]):
            out.append(f"{'MISSING' if k == 0 else '':10}{m}")
        out.append("verdict   the session cannot serve a run until the above is fixed")
    else:
        out.append(f"verdict   the session can serve: {rep['command']}")
    return "\n".join(out)
