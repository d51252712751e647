"""What the status lines say: the step, its best quality against the stopping threshold, the
outcome when the episode ended there, and episode labels.

Pure functions of the records (no viser): the app and the tests call the same ones.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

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
