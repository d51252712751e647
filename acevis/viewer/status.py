"""What the status lines say: the step, its best quality against the stopping threshold, the
outcome when the episode ended there, episode labels, and the initial camera framing.

Pure functions of the records (no viser): the app and the tests call the same ones.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from acevis.core.records import EpisodeEnd, EpisodeStart, StepRecord, StopReason


def format_quality(q: float, threshold: float | None = None, digits: int = 3) -> str:
    """``q`` with ``digits`` decimals, more where rounding would put it on the other side of
    ``threshold`` (0.9496 against q_max 0.95 reads "0.9496", never "0.950")."""
    text = f"{q:.{digits}f}"
    if threshold is None or not np.isfinite(q):
        return text
    for d in range(digits, 9):
        text = f"{q:.{d}f}"
        shown = float(text)
        if (shown > threshold) == (q > threshold) and (shown == threshold) == (q == threshold):
            return text
    return repr(float(q))


def loop_setting(start: EpisodeStart | None, name: str, default: float) -> float:
    """A recorded loop setting (``config["loop"][name]``), else ``default``."""
    loop = start.config.get("loop", {}) if start is not None and isinstance(start.config, dict) else {}
    try:
        return float(loop.get(name, default))
    except (TypeError, ValueError):
        return default


def stop_text(rec: StepRecord, end: EpisodeEnd | None, last: bool, q_min: float) -> str:
    """``"continue"``, or why the loop stopped here and what came of it ("max_views · aborted:
    best 0.612 < q_min 0.900")."""
    if rec.stop_reason is StopReason.CONTINUE and not last:
        return "continue"
    parts = [rec.stop_reason.value]
    if last and end is not None:
        out = end.outcome.value
        if out == "aborted":
            best = float(end.info.get("best_quality", rec.best_quality))
            out += f" (best {format_quality(best, q_min)} < q_min {q_min:.2f}: no grasp executed)"
        elif out == "not_executable":
            out = "not executed"
        parts.append(f"**{out}**")
    elif last:
        parts.append("no end recorded")
    return " · ".join(parts)


def step_status(rec: StepRecord, index: int, n_steps: int, start: EpisodeStart | None, end: EpisodeEnd | None,
                live: bool = False) -> str:
    """The line under the step slider: ``"step 1 of 0–2 · best quality 0.947 (q_max 0.95) · continue"``.

    ``index`` is the slider position (0-based, as its marks), ``n_steps`` the steps recorded so far.
    """
    q_max = loop_setting(start, "q_max", 0.95)
    q_min = loop_setting(start, "q_min", 0.9)
    last = index >= n_steps - 1 and not live
    tail = " · live, more to come" if live else ""
    return (f"step **{index}** of 0–{n_steps - 1}{tail} · best quality **{format_quality(rec.best_quality, q_max)}** "
            f"(q_max {q_max:g}) · {stop_text(rec, end, last, q_min)}")


def episode_label(start: EpisodeStart | None, path: Path | None = None) -> str:
    """``"<run folder> · <policy> · seed <seed>"``: the folder a recording lives in names it (every
    run writes an ``episode.mcap``); other file names keep their stem. Live runs: ``"live · ..."``."""
    who = f"{start.policy} · seed {start.setup.seed}" if start is not None else "waiting for an episode"
    if path is None:
        return f"live · {who}"
    p = Path(path)
    name = p.parent.name if p.stem == "episode" and p.parent.name else p.stem
    return f"{name} · {who}"


def unique_label(label: str, taken: list[str]) -> str:
    """``label``, or ``label (2)``, ``(3)`` ... when it is already in ``taken``."""
    if label not in taken:
        return label
    k = 2
    while f"{label} ({k})" in taken:
        k += 1
    return f"{label} ({k})"


@dataclass
class Framing:
    """A browser camera: ``position`` looking at ``look_at`` with +z up (world, metres)."""

    position: tuple[float, float, float]
    look_at: tuple[float, float, float]
    up: tuple[float, float, float] = (0.0, 0.0, 1.0)


def frame_scene(centre: NDArray[np.floating], points: NDArray[np.floating], fov_y: float = np.deg2rad(50.0),
                aspect: float = 1.4, direction: NDArray[np.floating] | None = None,
                margin: float = 1.08, panel: float = 0.0) -> Framing:
    """A camera that looks at ``centre`` from ``direction`` (default: front-left, 35 degrees up)
    far enough that every point of ``points`` (N, 3) (the TSDF cube, the episode's cameras)
    lies inside a ``fov_y`` x ``aspect`` view with ``margin``, and no point is nearer than 10 cm
    to the eye (a camera drawn at the eye covers the page). ``panel``: the share of the view's
    width on the right that the control panel covers; the scene is framed in the rest."""
    from acevis.core.geometry import look_at

    c = np.asarray(centre, np.float64)
    d = np.asarray(direction if direction is not None else [-0.55, -0.65, 0.52], np.float64)
    d /= np.linalg.norm(d)
    pts = np.asarray(points, np.float64).reshape(-1, 3)
    tan_y, tan_x = np.tan(0.5 * fov_y), np.tan(0.5 * fov_y) * aspect
    right = np.cross(-d, np.array([0.0, 0.0, 1.0]))
    right /= np.linalg.norm(right)
    # the optical axis is turned right so that the centre shows at u = -panel (mid-way in the free part)
    theta = np.arctan(panel * tan_x)
    axis = np.cos(theta) * -d + np.sin(theta) * right

    def fits(dist: float) -> bool:
        eye = c + dist * d
        T = look_at(eye, eye + axis)
        cam = (pts - eye) @ T[:3, :3]  # camera frame: x right, y down, z forward
        z = cam[:, 2]
        if len(pts) and np.any(z < 0.1):
            return False
        u, v = cam[:, 0] / z / tan_x, cam[:, 1] / z / tan_y
        return bool(np.all(u >= -1 / margin) and np.all(u <= (1 - 2 * panel) / margin) and np.all(np.abs(v) <= 1 / margin))

    dist = 0.3
    while not fits(dist) and dist < 20.0:
        dist *= 1.04
    eye = c + dist * d
    return Framing(tuple(float(v) for v in eye), tuple(float(v) for v in eye + dist * axis))  # type: ignore[arg-type]


def scene_points(ep: Any) -> NDArray[np.float64]:
    """What the framing must show of an episode: the TSDF cube's corners and every camera position."""
    pts: list[NDArray[np.float64]] = []
    if ep.steps:
        snap = ep.steps[0].tsdf
        corners = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)], np.float64) * snap.size
        pts.append(corners @ snap.T_world_task[:3, :3].T + snap.T_world_task[:3, 3])
        pts.append(np.stack([s.observation.T_world_cam[:3, 3] for s in ep.steps]))
        for s in ep.steps:
            if s.candidates:
                pts.append(np.stack([c.T_world_cam[:3, 3] for c in s.candidates]))
    elif ep.start is not None:
        b = ep.start.setup.target_bbox
        pts.append(np.stack([b.lo, b.hi]))
        pts.append(ep.start.setup.T_world_cam0[None, :3, 3])
    return np.concatenate(pts) if pts else np.zeros((0, 3))
