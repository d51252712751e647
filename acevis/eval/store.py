"""``episodes.csv``: one row per finished (policy, seed) episode, appended by the parent only.

The file is the evaluation's state: a rerun reads it and runs only the missing episodes. Each
row is written with one ``write`` + ``flush`` + ``fsync``; a row torn by a kill (no final newline)
is cut off when the file is next opened, so the file always parses.

Columns (one episode each): see :data:`COLUMNS`. Per-step and per-budget values are
``;``-separated lists (step 0 first, budget k = 1 first).
"""

from __future__ import annotations

import csv
import io
import os
from collections.abc import Iterable
from pathlib import Path
from typing import Any

COLUMNS: tuple[str, ...] = (
    "policy",
    "seed",
    "episode",
    "outcome",
    "success",
    "n_views",
    "stop_reason",
    "best_quality",
    "executed_quality",
    "exec_reason",
    "planning_time",
    "episode_time",
    "robot_time",
    "wall_time",
    "cpu_time",
    "budget_outcomes",
    "budget_quality",
    "step_best_quality",
    "step_chosen_score",
    "step_n_reachable",
    "step_plan_time",
    "scene_hash",
    "target_bbox",
    "checkpoint_hash",
    "config_hash",
    "worker",
    "recording",
    "error",
)
"""Column order of ``episodes.csv``.

policy, seed, episode (index i, seed = seed_base + i); outcome: success | failure | aborted |
not_executable | error; success: 1/0; n_views: observations taken (the first included);
stop_reason: why the loop stopped (quality_reached, max_views, policy_done, no_gain,
no_candidates); best_quality: best current grasp quality after the last view; executed_quality:
quality of the executed grasp ('' if none); exec_reason: what the executed grasp did (success,
closed_empty, slipped, collision_pregrasp, lifted_other, ik_unreachable; '' if none was executed;
see :mod:`acevis.eval.comparisons`); planning_time: seconds in grasp detection + view
planning; episode_time: seconds of the whole episode (reset, observations, execution);
robot_time: seconds on the source's clock from the start to the end of the episode (the arm's
motion between views at the nominal speed, the pictures and the grasp's simulated execution;
'' where the source keeps no clock);
wall_time: seconds the worker spent on the task (episode + budget trials + logging);
cpu_time: CPU seconds of the worker process for the task (all its threads: the recording
writers included);
budget_outcomes: the outcome the episode would have had with a view budget T_max = k, for
k = 1..T_max (see :mod:`acevis.eval.metrics`); budget_quality: the quality of the grasp each of
those budgets picked ('' where none; see :mod:`acevis.eval.thresholds`); step_best_quality: best current quality per
step; step_chosen_score: score of the chosen next view per step ('' where the loop stopped);
step_n_reachable: reachable candidate views per step; step_plan_time: detect + plan seconds per
step; scene_hash: a hash of the scene (target bbox and object poses) for seeding checks;
target_bbox: x0;y0;z0;x1;y1;z1; checkpoint_hash: the model's ('' for model-free policies);
config_hash: hash of everything that determines the episode (see :mod:`acevis.eval.spec`);
worker: host:pid that ran it; recording: folder of the .rrd/.mcap ('' if not logged); error:
the exception text when outcome is 'error'.
"""


class EpisodeStoreError(RuntimeError):
    """episodes.csv cannot be used (unknown columns, unreadable)."""


def _repair_torn_tail(path: Path) -> None:
    """Cut a last line that lacks its newline (a write interrupted by a kill)."""
    size = path.stat().st_size
    if size == 0:
        return
    with path.open("rb+") as f:
        f.seek(size - 1)
        if f.read(1) == b"\n":
            return
        block = min(size, 1 << 20)
        f.seek(size - block)
        tail = f.read(block)
        cut = tail.rfind(b"\n")
        f.truncate(size - block + cut + 1 if cut >= 0 else 0)


def read_rows(path: str | Path) -> list[dict[str, str]]:
    """All complete rows of an ``episodes.csv`` as dicts of strings (empty list if absent)."""
    path = Path(path)
    if not path.exists():
        return []
    text = path.read_text()
    if text and not text.endswith("\n"):  # a torn last row: ignore it (the writer cuts it later)
        text = text[: text.rfind("\n") + 1]
    if not text.strip():
        return []
    reader = csv.DictReader(io.StringIO(text))
    header = reader.fieldnames or []
    missing = [c for c in ("policy", "seed", "outcome", "n_views") if c not in header]
    if missing:
        raise EpisodeStoreError(f"{path}: not an acevis episodes.csv (missing columns {missing}; header {header})")
    return [dict(r) for r in reader if r.get("policy")]


def _add_columns(path: Path) -> None:
    """Rewrite ``path`` (an ``episodes.csv`` whose columns are a subset of :data:`COLUMNS`: an older
    acevis wrote it) with every column, the new ones empty; atomic (a temporary file replaces it),
    so a kill midway leaves the old file whole."""
    rows = read_rows(path)
    tmp = path.with_suffix(".csv.tmp")
    with tmp.open("w", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(COLUMNS)
        for r in rows:
            w.writerow([r.get(c) or "" for c in COLUMNS])
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


class EpisodeStore:
    """Appends rows to ``episodes.csv`` (parent process only), durable after each row."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if self.path.exists():
            _repair_torn_tail(self.path)
            with self.path.open(newline="") as f:
                header = next(csv.reader(f), None)
            if header is not None and list(header) != list(COLUMNS) and set(header) < set(COLUMNS):
                _add_columns(self.path)  # an older acevis's file: only columns added since are missing
                header = list(COLUMNS)
            if header is not None and list(header) != list(COLUMNS):
                unknown = sorted(set(header) ^ set(COLUMNS))
                raise EpisodeStoreError(
                    f"{self.path}: written by another acevis version (columns differ: {unknown}); "
                    "use a new --out folder"
                )
            new = header is None
        else:
            new = True
        self._f = self.path.open("a", newline="")
        if new:
            self._write_line(list(COLUMNS))

    def _write_line(self, values: list[Any]) -> None:
        buf = io.StringIO()
        csv.writer(buf, lineterminator="\n").writerow(values)
        self._f.write(buf.getvalue())
        self._f.flush()
        os.fsync(self._f.fileno())

    def append(self, row: dict[str, Any]) -> None:
        """Write one episode row (keys: :data:`COLUMNS`; missing ones are left empty)."""
        unknown = set(row) - set(COLUMNS)
        if unknown:
            raise EpisodeStoreError(f"row has unknown columns {sorted(unknown)}")
        self._write_line([_fmt(row.get(c, "")) for c in COLUMNS])

    def extend(self, rows: Iterable[dict[str, Any]]) -> None:
        for r in rows:
            self.append(r)

    def close(self) -> None:
        if not self._f.closed:
            self._f.close()

    def __enter__(self) -> EpisodeStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _fmt(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "1" if v else "0"
    if isinstance(v, float):
        return repr(round(v, 6)) if abs(v) < 1e15 else repr(v)
    if isinstance(v, list | tuple):
        return ";".join(_fmt(x) for x in v)
    return str(v)
