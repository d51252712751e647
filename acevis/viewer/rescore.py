""""Score all candidates": every candidate view of a recorded step scored again, next to what the run
recorded, and the table that shows it.

The *re-scored* column is the recording's own policy with the recording's own configuration:

* breyer-ig: :class:`~acevis.viewer.scoring.InformationGainScorer` with the recorded
  ``downsample`` (information gain is deterministic, so this is the policy's number);
* ace-nbv and the other registry policies: :class:`~acevis.viewer.replay.PolicyReplay` (the policy
  rebuilt from its recorded config and replayed from step 0 with the loop's seeded generator, so
  its random grasp centres repeat).

For a recording made at the current commit with the same checkpoint, re-scored equals recorded;
the difference column shows any drift, and the notes say where it is expected (another commit,
checkpoint, or a config field the recording predates). Other scorers (information gain on an
ace-nbv recording, the model on a breyer-ig one) add columns in their own units, without a
difference (they measure something else).
"""

from __future__ import annotations

import html
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from acevis.core.records import EpisodeStart, StepRecord
from acevis.viewer.legends import score_unit
from acevis.viewer.scoring import ViewScorer


@dataclass
class RescoreRow:
    """One candidate: its index, reachability, the recorded score, the re-scored one (NaN when the
    recording's policy could not be re-run) and the other scorers' scores by name."""

    index: int
    reachable: bool
    recorded: float
    rescored: float
    scores: dict[str, float] = field(default_factory=dict)

    @property
    def difference(self) -> float:
        return self.rescored - self.recorded


@dataclass
class Rescore:
    """A "score all" result for step ``step`` of the episode labelled ``episode``."""

    episode: str
    step: int
    policy: str
    rows: list[RescoreRow]
    chosen: int | None
    method: str
    """How "re-scored" was computed (or why it could not be)."""
    notes: list[str] = field(default_factory=list)
    seconds: dict[str, float] = field(default_factory=dict)
    units: dict[str, str] = field(default_factory=dict)

    @property
    def rescored(self) -> NDArray[np.float64]:
        return np.array([r.rescored for r in self.rows], np.float64)

    @property
    def max_abs_difference(self) -> float:
        d = np.abs(np.array([r.difference for r in self.rows], np.float64))
        return float(np.nanmax(d)) if np.isfinite(d).any() else float("nan")

    def colour_scores(self) -> tuple[NDArray[np.float64], str] | None:
        """The scores the candidate frustums are recoloured by, and what they are."""
        if np.isfinite(self.rescored).any():
            return self.rescored, f"re-scored {self.policy}"
        for name in self.units:
            s = np.array([r.scores.get(name, np.nan) for r in self.rows], np.float64)
            if np.isfinite(s).any():
                return s, name
        return None


def best_reachable(rows: list[RescoreRow], key: Callable[[RescoreRow], float]) -> int | None:
    """Index of the reachable row with the highest finite ``key``."""
    ok = [r for r in rows if r.reachable and np.isfinite(key(r))]
    return max(ok, key=key).index if ok else None


def rescore_step(label: str, start: EpisodeStart, rec: StepRecord, bbox: Any, scorers: list[ViewScorer],
                 replay: Any | None, replay_error: str = "", others: bool = True, key: Any = None) -> Rescore:
    """Score every candidate of ``rec`` (see module docstring). ``replay``: the episode's
    :class:`~acevis.viewer.replay.PolicyReplay` (None: not available, ``replay_error`` says why);
    ``others``: add a column per other scorer; ``key``: the step's key in the scorers' caches."""
    policy = start.policy
    poses = np.stack([c.T_world_cam for c in rec.candidates])
    key = key if key is not None else (label, rec.step)
    seconds: dict[str, float] = {}
    notes: list[str] = []
    rescored = np.full(len(poses), np.nan)
    own: Any = None
    if policy == "breyer-ig":  # deterministic: the viewer's scorer with the recorded downsample is the policy's
        from acevis.viewer.scoring import InformationGainScorer

        own = next((s for s in scorers if s.name == policy), None) or InformationGainScorer()
    if own is not None:
        res = own.score(key, rec, bbox, poses, start=start, images=False)
        rescored, seconds["re-scored"] = res.scores, res.seconds
        method = f"information gain with the recorded downsample {own.settings(start)['downsample']}"  # type: ignore[attr-defined]
    elif replay is not None:
        t0 = time.perf_counter()
        step = replay.step(rec.step)
        rescored, seconds["re-scored"] = step.scores, time.perf_counter() - t0
        method = f"{policy} rebuilt from the recorded config and replayed from step 0 (seed {replay.seed})"
        notes += replay.notes
    else:
        method = f"{policy} could not be re-run here: {replay_error or 'no replay available'}"
    units: dict[str, str] = {}
    other: dict[str, NDArray[np.float64]] = {}
    for s in scorers if others else []:
        if s.name == policy:
            continue
        r = s.score(key, rec, bbox, poses, start=start, images=False)  # the table needs the scores only
        seconds[s.name], units[s.name], other[s.name] = r.seconds, s.unit, r.scores
    rows = [RescoreRow(k, bool(c.reachable), float(c.score), float(rescored[k]),
                       {n: float(v[k]) for n, v in other.items()}) for k, c in enumerate(rec.candidates)]
    return Rescore(label, rec.step, policy, rows, rec.chosen, method, notes, seconds, units)


def _score_of(name: str) -> Callable[[RescoreRow], float]:
    def key(r: RescoreRow) -> float:
        return r.scores.get(name, float("nan"))

    return key


def _cell(v: float, digits: int = 4) -> str:
    return "–" if not np.isfinite(v) else f"{v:.{digits}g}"


def rescore_html(res: Rescore) -> str:
    """The table as HTML: one line per header (no wrapping), scrolled sideways when wider than
    the panel; marks the recorded choice and each column's pick."""
    names = list(res.units)
    picks = {"re-scored": best_reachable(res.rows, lambda r: r.rescored)}
    for n in names:
        picks[n] = best_reachable(res.rows, _score_of(n))
    heads = ["view", "recorded", "re-scored", "Δ"] + names + ["picked by"]
    th = "".join(f'<th style="padding:1px 6px;text-align:right">{html.escape(h)}</th>' for h in heads)
    body = []
    for r in res.rows:
        marks = (["run"] if r.index == res.chosen else []) + [n for n, k in picks.items() if k == r.index]
        cells = [f"{r.index}{'' if r.reachable else ' ✕'}", _cell(r.recorded), _cell(r.rescored),
                 _cell(r.difference, 2) if np.isfinite(r.difference) else "–"]
        cells += [_cell(r.scores.get(n, np.nan)) for n in names] + [", ".join(marks)]
        weight = "font-weight:bold;" if r.index == res.chosen else ""
        body.append("<tr>" + "".join(f'<td style="padding:1px 6px;text-align:right;{weight}">{html.escape(c)}</td>'
                                     for c in cells) + "</tr>")
    table = (f'<div style="overflow-x:auto;max-width:100%"><table style="border-collapse:collapse;'
             f'white-space:nowrap;font-size:12px;font-variant-numeric:tabular-nums">'
             f"<thead><tr>{th}</tr></thead><tbody>{''.join(body)}</tbody></table></div>")
    return table


def rescore_summary(res: Rescore) -> str:
    """The markdown above and below the table: what was re-scored with what, units, agreement."""
    unit = score_unit(res.policy)
    lines = [f"**{res.episode} · step {res.step}** · {len(res.rows)} candidates · {res.policy} scores: {unit}",
             f"re-scored: {res.method}"]
    d = res.max_abs_difference
    if np.isfinite(d):
        lines.append("re-scored = recorded for every view" if d == 0.0
                     else f"largest |re-scored − recorded| = **{d:.3g}**")
    lines += [f"*{n}*" for n in res.notes]
    lines += [f"{n}: {u}" for n, u in res.units.items()]
    lines.append("✕ = unreachable · picked by: the run's choice (run) and each column's best reachable view")
    lines.append(" · ".join(f"{n} {1e3 * s:.0f} ms" for n, s in res.seconds.items()))
    return "  \n".join(lines)
