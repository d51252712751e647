"""An ``acevis eval`` output folder as the web app sees it: the episodes (``episodes.csv``), the
resolved configuration (``config.json``), the tables and plots, and which episodes have a
recording to replay.

Loading reads ``episodes.csv`` once (:func:`acevis.eval.store.read_rows`) and lists the recording
folder once (``episodes/<policy>-seed<k>/``, as ``--log failures|all`` and the viewer's re-runs
write it); no recording is opened until one is asked for, so a 400 x 8 folder loads in the time it
takes to parse its CSV. :meth:`EvalFolder.query` filters, sorts and cuts one page: the GUI only
ever holds a page of rows.

Filters are words, case-insensitive, all of which must hold (:func:`parse_filter`): a policy name
("ace-nbv"), an outcome ("failures", "success", "aborted", "errors"), a stop reason
("max_views"), a seed ("1000003" or "seed=1000003"), "recorded" / "unrecorded", or a comparison
on views, quality, time or seed ("views>=3", "quality<0.9"), or on an evaluation of the hard
scenes a family ("shelf", "tall-neighbours"). Several policies, outcomes or families mean either
of them: "ace-nbv breyer-ig failures".
"""

from __future__ import annotations

import json
import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

OUTCOME_WORDS: dict[str, str] = {
    "success": "success", "successes": "success", "succeeded": "success", "successful": "success",
    "failure": "failure", "failures": "failure", "failed": "failure", "fail": "failure", "fails": "failure",
    "aborted": "aborted", "abort": "aborted", "aborts": "aborted",
    "error": "error", "errors": "error",
    "not_executable": "not_executable", "ne": "not_executable", "unexecutable": "not_executable",
}
"""Filter words for an outcome."""
STOP_REASONS = ("quality_reached", "max_views", "policy_done", "no_gain", "no_candidates")
SORT_KEYS: dict[str, str] = {"policy": "policy", "seed": "seed", "outcome": "outcome", "#views": "n_views",
                             "best quality": "best_quality", "time": "episode_time"}
"""Column title -> :class:`EvalRow` attribute the table sorts by."""
FIELDS = {"views": "n_views", "quality": "best_quality", "time": "episode_time", "seed": "seed"}
_COMPARE = re.compile(r"^(views|quality|time|seed)(<=|>=|=|<|>)(-?[0-9.]+)$")


class EvalFolderError(RuntimeError):
    """The folder is not a usable evaluation (no episodes.csv, unreadable); the message says why."""


def is_eval_folder(path: str | Path) -> bool:
    """Whether ``path`` is an ``acevis eval`` output folder (it holds an ``episodes.csv``)."""
    p = Path(path)
    return p.is_dir() and (p / "episodes.csv").is_file()


def _float(text: str | None) -> float:
    try:
        return float(text) if text not in (None, "") else math.nan
    except ValueError:
        return math.nan


@dataclass
class EvalRow:
    """One episode of the evaluation: ``index`` (its line in episodes.csv, 0 = first episode),
    the table's columns, and the ``recording`` to replay (an ``episode.mcap``; None if not logged)."""

    index: int
    policy: str
    seed: int
    episode: int
    outcome: str
    n_views: int
    best_quality: float
    episode_time: float
    stop_reason: str
    recording: Path | None = None
    raw: dict[str, str] = field(default_factory=dict, repr=False)
    family: str = ""
    """The hard scene family of the episode's seed ('' for packed clutter)."""

    @property
    def folder_name(self) -> str:
        """The recording folder the evaluation writes for this episode."""
        return f"{self.policy}-seed{self.seed}"


@dataclass
class Page:
    """One page of a query: ``rows`` (at most the page size), the ``total`` that matched, the
    ``page`` index and ``pages`` count, and ``problems`` with the filter (unknown words)."""

    rows: list[EvalRow]
    total: int
    page: int
    pages: int
    problems: list[str] = field(default_factory=list)


@dataclass
class Filter:
    """A parsed filter (see module docstring)."""

    policies: set[str] = field(default_factory=set)
    outcomes: set[str] = field(default_factory=set)
    stops: set[str] = field(default_factory=set)
    families: set[str] = field(default_factory=set)
    recorded: bool | None = None
    compares: list[tuple[str, str, float]] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)

    def __call__(self, r: EvalRow) -> bool:
        if self.policies and r.policy not in self.policies:
            return False
        if self.outcomes and r.outcome not in self.outcomes:
            return False
        if self.stops and r.stop_reason not in self.stops:
            return False
        if self.families and r.family not in self.families:
            return False
        if self.recorded is not None and (r.recording is not None) != self.recorded:
            return False
        for attr, op, v in self.compares:
            x = float(getattr(r, attr))
            if not {"<": x < v, "<=": x <= v, ">": x > v, ">=": x >= v, "=": x == v}[op]:
                return False
        return True


def parse_filter(text: str, policies: list[str], families: list[str] | tuple[str, ...] = ()) -> Filter:
    """The :class:`Filter` for ``text`` given the evaluation's ``policies`` and scene ``families``
    (unknown words are listed in ``problems`` and ignored)."""
    f = Filter()
    known = {p.lower(): p for p in policies}
    for word in text.lower().replace(",", " ").split():
        if word in known:
            f.policies.add(known[word])
        elif word in families:
            f.families.add(word)
        elif word in OUTCOME_WORDS:
            f.outcomes.add(OUTCOME_WORDS[word])
        elif word in STOP_REASONS:
            f.stops.add(word)
        elif word in ("recorded", "logged", "with-recording"):
            f.recorded = True
        elif word in ("unrecorded", "unlogged", "no-recording"):
            f.recorded = False
        elif word.isdigit() or word.startswith("seed="):
            f.compares.append(("seed", "=", float(word.split("=")[-1])))
        elif m := _COMPARE.match(word):
            f.compares.append((FIELDS[m.group(1)], m.group(2), float(m.group(3))))
        else:
            close = [p for p in policies if word in p.lower()]
            if close:
                f.policies.update(close)
            else:
                fams = f"; families: {', '.join(families)}" if families else ""
                f.problems.append(f"unknown filter word {word!r} (policies: {', '.join(policies)}; outcomes: "
                                  f"success, failure, aborted, error{fams}; or views>=N, quality<Q, seed=S, recorded)")
    return f


class EvalFolder:
    """An evaluation output folder (see module docstring). Raises :class:`EvalFolderError`."""

    def __init__(self, path: str | Path) -> None:
        from acevis.eval.store import EpisodeStoreError, read_rows

        self.path = Path(path)
        csv_path = self.path / "episodes.csv"
        if not csv_path.is_file():
            raise EvalFolderError(f"{self.path}: no episodes.csv (is it an `acevis eval --out` folder?)")
        try:
            raw = read_rows(csv_path)
        except (EpisodeStoreError, OSError, UnicodeDecodeError) as e:
            raise EvalFolderError(f"{csv_path}: {e}") from e
        if not raw:
            raise EvalFolderError(f"{csv_path}: no episodes in it (the evaluation wrote no row: was it stopped "
                                  "before its first episode finished?)")
        self.config: dict[str, Any] = {}
        if (self.path / "config.json").is_file():
            try:
                self.config = json.loads((self.path / "config.json").read_text())
            except ValueError as e:
                raise EvalFolderError(f"{self.path / 'config.json'}: not JSON ({e})") from e
        recorded = self._recordings()
        self.rows = [self._row(i, r, recorded) for i, r in enumerate(raw)]
        from acevis.eval.families import scene_set_of

        scenes = scene_set_of(self.config)
        self.families: list[str] = []
        if scenes.startswith("hard"):
            from acevis.sim.hard_scenes import SceneSetError, family_of

            try:
                for row in self.rows:
                    row.family = family_of(scenes, row.seed) or ""
            except SceneSetError:
                pass  # a scene set this version does not know: no family filter
            self.families = list(dict.fromkeys(r.family for r in self.rows if r.family))
        seen = list(dict.fromkeys(r.policy for r in self.rows))
        order = [p for p in self.config.get("policies", []) if p in seen]
        self.policies = order + [p for p in seen if p not in order]
        self.plots = [self.path / n for n in ("rates.png", "views.png", "k_views.png") if (self.path / n).is_file()]
        md = self.path / "table.md"
        self.table_md = md.read_text() if md.is_file() else ""

    def _recordings(self) -> dict[str, Path]:
        """Folder name -> its ``episode.mcap``, from one listing of ``episodes/``."""
        out: dict[str, Path] = {}
        root = self.path / "episodes"
        if not root.is_dir():
            return out
        with os.scandir(root) as it:
            for entry in it:
                mcap = Path(entry.path) / "episode.mcap"
                if entry.is_dir() and mcap.is_file():
                    out[entry.name] = mcap
        return out

    def _row(self, i: int, r: dict[str, str], recorded: dict[str, Path]) -> EvalRow:
        row = EvalRow(i, r["policy"], int(_float(r.get("seed")) if r.get("seed") else -1),
                      int(_float(r.get("episode")) if r.get("episode") else i), r.get("outcome", ""),
                      int(_float(r.get("n_views")) if r.get("n_views") else 0), _float(r.get("best_quality")),
                      _float(r.get("episode_time")), r.get("stop_reason", ""), None, r)
        rec = r.get("recording") or ""
        if rec and (Path(rec) / "episode.mcap").is_file():
            row.recording = Path(rec) / "episode.mcap"
        else:
            row.recording = recorded.get(row.folder_name)
        return row

    def refresh_recording(self, row: EvalRow) -> None:
        """Look again for ``row``'s recording (after a re-run wrote it)."""
        mcap = self.path / "episodes" / row.folder_name / "episode.mcap"
        row.recording = mcap if mcap.is_file() else row.recording

    def query(self, text: str = "", sort: str = "seed", descending: bool = False, page: int = 0,
              page_size: int = 15) -> Page:
        """Rows matching ``text`` (:func:`parse_filter`), sorted by ``sort`` (a :data:`SORT_KEYS`
        title or attribute; NaN last), page ``page`` (clamped) of ``page_size`` rows."""
        f = parse_filter(text, self.policies, self.families)
        hits = [r for r in self.rows if f(r)]
        attr = SORT_KEYS.get(sort, sort)
        if hits and not hasattr(hits[0], attr):
            raise ValueError(f"cannot sort by {sort!r}: one of {', '.join(SORT_KEYS)}")

        def key(r: EvalRow) -> tuple[int, Any, int, str]:
            v = getattr(r, attr)
            missing = isinstance(v, float) and math.isnan(v)
            return (1 if missing else 0, 0 if missing else v, r.seed, r.policy)

        ok = sorted((r for r in hits if not _missing(r, attr)), key=key, reverse=descending)
        hits = ok + [r for r in hits if _missing(r, attr)]
        pages = max(1, math.ceil(len(hits) / page_size))
        page = min(max(int(page), 0), pages - 1)
        problems = list(f.problems) + ([] if hits else self.seed_problems(f))
        return Page(hits[page * page_size:(page + 1) * page_size], len(hits), page, pages, problems)

    def seed_problems(self, f: Filter) -> list[str]:
        """Why a filter on seeds matched nothing: the seeds asked for that are not in this
        evaluation, and where its seeds are (``"no episode has seed 5: this evaluation's 400 seeds
        run from 1000000 to 1000399"``)."""
        seeds = sorted({r.seed for r in self.rows})
        if not seeds:
            return []
        have = set(seeds)
        span = (f"this evaluation's {len(seeds)} seed{'s' if len(seeds) != 1 else ''} run from {seeds[0]} to "
                f"{seeds[-1]}" if len(seeds) > 1 else f"this evaluation has seed {seeds[0]} only")
        out = []
        for attr, op, v in f.compares:
            if attr != "seed":
                continue
            if op == "=" and int(v) not in have:
                out.append(f"no episode has seed {int(v)}: {span}")
            elif op != "=" and not any(Filter(compares=[(attr, op, v)])(r) for r in self.rows):
                out.append(f"no episode has seed{op}{int(v) if float(v).is_integer() else v}: {span}")
        return out

    def same_seed(self, row: EvalRow) -> list[EvalRow]:
        """The other policies' episodes on ``row``'s seed (the same scene)."""
        return [r for r in self.rows if r.seed == row.seed and r.policy != row.policy]

    def counts(self) -> dict[str, dict[str, int]]:
        """Policy -> outcome -> episodes."""
        out: dict[str, dict[str, int]] = {}
        for r in self.rows:
            d = out.setdefault(r.policy, {})
            d[r.outcome] = d.get(r.outcome, 0) + 1
        return out


def _missing(r: EvalRow, attr: str) -> bool:
    v = getattr(r, attr)
    return isinstance(v, float) and math.isnan(v)
