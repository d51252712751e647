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


OUTCOMES: frozenset[str] = frozenset({"success", "failure", "aborted", "not_executable", "error"})
"""Values of the ``outcome`` column."""

NUMBER_COLUMNS: tuple[str, ...] = ("best_quality", "executed_quality", "planning_time", "episode_time", "robot_time",
                                   "wall_time", "cpu_time")
"""Columns holding one number each (or nothing)."""


def _row_problem(r: dict[str, str | None]) -> str | None:
    """What is wrong with one row read back (None when it is an episode row this acevis wrote)."""
    if any(v is None for v in r.values()):
        n = sum(v is not None for v in r.values())
        return f"has {n} of {len(r)} fields (cut short)"
    if None in r:  # DictReader's key for fields beyond the header
        return "has more fields than the header"
    if not r.get("policy"):
        return "has no policy"
    seed = str(r.get("seed", ""))
    if not seed.lstrip("-").isdigit():
        return f"field 'seed' = {seed[:40]!r} is not a whole number"
    if r.get("outcome") not in OUTCOMES:
        return f"field 'outcome' = {str(r.get('outcome'))[:40]!r} is not one of {sorted(OUTCOMES)}"
    nv = str(r.get("n_views", ""))
    if not nv.isdigit():
        return f"field 'n_views' = {nv[:40]!r} is not a whole number >= 0"
    succ = r.get("success", "")
    if succ not in ("0", "1", "") or (succ == "1") != (r["outcome"] == "success") and succ != "":
        return f"field 'success' = {str(succ)[:10]!r} does not match outcome {r['outcome']!r}"
    for c in NUMBER_COLUMNS:
        v = r.get(c)
        if v:
            try:
                float(v)
            except ValueError:
                return f"field {c!r} = {v[:40]!r} is not a number"
    return None


def read_rows(path: str | Path) -> list[dict[str, str]]:
    """All complete rows of an ``episodes.csv`` as dicts of strings (empty list if absent).

    Every row is checked (:func:`_row_problem`) and a (policy, seed) may appear once: a damaged or
    edited file raises :class:`EpisodeStoreError` naming the line, never counts a row twice."""
    path = Path(path)
    if not path.exists():
        return []
    text = path.read_text(errors="replace")
    if text and not text.endswith("\n"):  # a torn last row: ignore it (the writer cuts it later)
        text = text[: text.rfind("\n") + 1]
    if not text.strip():
        return []
    reader = csv.DictReader(io.StringIO(text))
    header = reader.fieldnames or []
    missing = [c for c in ("policy", "seed", "outcome", "n_views") if c not in header]
    if missing:
        raise EpisodeStoreError(f"{path}: not an acevis episodes.csv (missing columns {missing}; header {header})")
    rows: list[dict[str, str]] = []
    first_line: dict[tuple[str, str], int] = {}
    try:
        for r in reader:
            line = reader.line_num
            problem = _row_problem(r)
            if problem:
                raise EpisodeStoreError(f"{path}: line {line} {problem}; fix or remove that row")
            key = (str(r["policy"]), str(int(r["seed"])))
            if key in first_line:
                raise EpisodeStoreError(f"{path}: line {line} repeats {key[0]} seed {key[1]} (first on line "
                                        f"{first_line[key]}); an episode is counted once: remove one of them")
            first_line[key] = line
            rows.append({k: v for k, v in r.items() if isinstance(k, str)})  # type: ignore[misc]
    except csv.Error as e:
        raise EpisodeStoreError(f"{path}: line {reader.line_num}: {e}") from None
    return rows


def check_rows_belong(rows: Iterable[dict[str, str]], path: str | Path, policies: Iterable[str],
                      seeds: range | set[int] | list[int]) -> None:
    """Raise :class:`EpisodeStoreError` naming the first row (line = index + 2) whose policy or seed is
    not part of the evaluation (``policies``, ``seeds`` from its config.json)."""
    pols = set(policies)
    allowed: range | set[int] = seeds if isinstance(seeds, range) else {int(s) for s in seeds}
    if isinstance(allowed, range):
        lo, hi = (allowed[0], allowed[-1]) if len(allowed) else (0, -1)
    else:
        lo, hi = (min(allowed), max(allowed)) if allowed else (0, -1)
    for i, r in enumerate(rows):
        if r["policy"] not in pols:
            raise EpisodeStoreError(f"{path}: line {i + 2}: policy {r['policy']!r} is not one of this evaluation's "
                                    f"{sorted(pols)} (config.json)")
        if int(r["seed"]) not in allowed:
            raise EpisodeStoreError(f"{path}: line {i + 2}: seed {r['seed']} is outside this evaluation's seeds "
                                    f"{lo}..{hi} (config.json)")


def check_against_config(rows: Iterable[dict[str, str]], path: str | Path, saved: dict[str, Any] | None) -> None:
    """:func:`check_rows_belong` with the policies and seeds an evaluation's ``config.json`` names
    (nothing to check when it names none)."""
    if not saved or "policies" not in saved or "episodes" not in saved:
        return
    base = int(saved.get("seed_base", 0))
    check_rows_belong(rows, path, saved["policies"], range(base, base + int(saved["episodes"])))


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
