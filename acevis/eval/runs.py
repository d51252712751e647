"""Evaluation runs read back from their folders, for comparisons across folders.

A *run* is one policy of one ``acevis eval`` folder: its episodes.csv rows and the loop settings
its config.json recorded (q_min, T_max, which grasp is executed). Labels are the policy name when
all runs come from one folder, else ``<folder name>/<policy>`` (the folder's full path where two
folders share a name).

A *pool* is several folders read as one (``a+b`` on the command line): replicates of the same
setting on other seeds (``--seed-base``), each policy's episodes concatenated. Their loop settings
must agree and a policy may not repeat a seed; a policy whose checkpoints differ between the
folders is pooled with a warning (:func:`pool_warnings`).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from acevis.eval.metrics import SINGLE_VIEW_POLICIES
from acevis.eval.store import EpisodeStoreError, check_against_config, read_rows


class RunError(ValueError):
    """A folder that is not a readable evaluation, or a policy it does not hold."""


@dataclass
class Run:
    """One policy's episodes from one evaluation folder."""

    label: str
    folder: Path
    """The (first) folder; ``folders`` holds every folder of a pool."""
    policy: str
    rows: list[dict[str, Any]]
    q_min: float
    """The q_min the episodes ran with (0 if the config does not say: then every threshold is
    treated as answerable; config.json of every acevis eval records it)."""
    t_max: int
    execute_grasp: str
    """'latest' or 'best-seen'."""
    single_view: bool
    folders: tuple[Path, ...] = ()
    folder_checkpoints: tuple[frozenset[str], ...] = ()
    """Per folder of ``folders``: the checkpoints (SHA-256) its episodes of this policy recorded."""

    @property
    def checkpoints(self) -> set[str]:
        """The model checkpoints (SHA-256) the episodes recorded (empty for model-free detectors)."""
        return {str(r.get("checkpoint_hash", "")) for r in self.rows} - {""}


def _loop_config(folder: Path) -> tuple[dict[str, Any], dict[str, Any]]:
    path = folder / "config.json"
    if not path.exists():
        return {}, {}
    try:
        saved = json.loads(path.read_text())
    except ValueError as e:
        raise RunError(f"{path}: not valid JSON ({e})") from None
    return saved, dict(saved.get("identity", {}).get("loop", {}))


def parse_pool(text: str) -> list[Path]:
    """``'a+b+c'`` -> the folders of one pool (a path that exists as written is one folder, '+' or not)."""
    if Path(text).exists() or "+" not in text:
        return [Path(text)]
    parts = [Path(t) for t in text.split("+") if t]
    if not parts:
        raise RunError(f"{text!r}: no folder in this pool")
    return parts


def _read_folder(folder: Path) -> tuple[list[dict[str, Any]], dict[str, Any], dict[str, Any]]:
    csv_path = folder / "episodes.csv"
    if not csv_path.exists():
        raise RunError(f"{csv_path} does not exist (not an acevis eval output folder)")
    saved, loop = _loop_config(folder)
    try:
        rows = read_rows(csv_path)
        check_against_config(rows, csv_path, saved)
    except EpisodeStoreError as e:
        raise RunError(str(e)) from None
    return rows, saved, loop


_POOLED_SETTINGS = ("q_min", "t_max", "q_max", "execute_grasp")


def _read_pool(group: Sequence[Path]) -> tuple[list[list[dict[str, Any]]], dict[str, Any], dict[str, Any]]:
    """The rows of every folder of ``group`` (one list per folder) and the first folder's settings;
    raises RunError when the loop settings differ or a policy repeats a seed."""
    rows, saved, loop = _read_folder(group[0])
    per_folder = [rows]
    seen = {(str(r["policy"]), str(r["seed"])): group[0] for r in rows}
    for folder in group[1:]:
        more, _, other = _read_folder(folder)
        diff = {k: (loop.get(k), other.get(k)) for k in _POOLED_SETTINGS if loop.get(k) != other.get(k)}
        if diff:
            raise RunError(f"{group[0]} and {folder} ran with other loop settings {diff}: they cannot be pooled")
        for r in more:
            key = (str(r["policy"]), str(r["seed"]))
            if key in seen:
                raise RunError(f"{folder}: {key[0]} seed {key[1]} is also in {seen[key]}: a pool joins "
                               "folders of different seeds (--seed-base)")
            seen[key] = folder
        per_folder.append(more)
    return per_folder, saved, loop


def load_runs(folders: Sequence[Path | Sequence[Path]], policies: Sequence[str] | None = None) -> list[Run]:
    """Every (folder, policy) run, in folder order then the folder's policy order; an entry that is
    a sequence of folders is a pool (see the module docstring), labelled ``<a>+<b>/<policy>``."""
    groups = [[Path(f)] if isinstance(f, (str, Path)) else [Path(x) for x in f] for f in folders]
    found: list[tuple[list[Path], str, list[list[dict[str, Any]]], dict[str, Any], dict[str, Any]]] = []
    for group in groups:
        per_folder, saved, loop = _read_pool(group)
        rows = [r for part in per_folder for r in part]
        names = list(dict.fromkeys(str(r["policy"]) for r in rows))
        if policies:
            names = [p for p in names if p in policies]
        if not names:
            raise RunError(f"{' + '.join(str(f / 'episodes.csv') for f in group)}: no episodes"
                           + (f" of {', '.join(policies)}" if policies else ""))
        for p in names:
            found.append((group, p, [[r for r in part if r["policy"] == p] for part in per_folder], saved, loop))
    unique = list(dict.fromkeys(tuple(f.resolve() for f in g) for g, *_ in found))
    multi = len(unique) > 1
    clash = len({tuple(f.name for f in g) for g in unique}) < len(unique)
    runs = []
    for group, p, parts, saved, loop in found:
        rows = [r for part in parts for r in part]
        name = "+".join(str(f) if clash else f.resolve().name for f in group)
        label = p if not multi else f"{name}/{p}"
        sv = saved.get("single_view_policies")
        runs.append(Run(
            label=label, folder=group[0], policy=p, rows=rows,
            q_min=float(loop.get("q_min", 0.0)), t_max=int(saved.get("t_max", loop.get("t_max", 8))),
            execute_grasp=str(loop.get("execute_grasp", "latest")),
            single_view=(p in sv) if sv is not None else p in SINGLE_VIEW_POLICIES,
            folders=tuple(group),
            folder_checkpoints=tuple(frozenset(str(r.get("checkpoint_hash", "")) for r in part) - {""}
                                     for part in parts),
        ))
    return runs


def pool_warnings(runs: Sequence[Run]) -> list[str]:
    """One line per pooled run whose folders recorded different checkpoints for it."""
    return [f"{r.label}: the pooled folders used different checkpoints ("
            + "; ".join(f"{f}: {', '.join(h[:10] for h in sorted(v)) or 'none'}"
                        for f, v in zip(r.folders, r.folder_checkpoints, strict=True))
            + ")"
            for r in runs if len(set(r.folder_checkpoints)) > 1]


def scene_mismatches(a: Run, b: Run) -> list[str]:
    """Seeds both runs ran whose recorded scene differs (``scene_hash``), sorted."""
    ha = {str(r["seed"]): r.get("scene_hash", "") for r in a.rows}
    return sorted(s for s, h in ((str(r["seed"]), r.get("scene_hash", "")) for r in b.rows)
                  if s in ha and h and ha[s] and h != ha[s])


def paired_rows(runs: Sequence[Run], rows: list[dict[str, Any]], reference: str) -> list[dict[str, Any]]:
    """``rows`` (labelled by run) without each run's seeds whose scene differs from the reference's."""
    by = {r.label: r for r in runs}
    drop = {(r.label, s) for r in runs if r.label != reference for s in scene_mismatches(by[reference], r)}
    return [x for x in rows if (x["policy"], str(x["seed"])) not in drop]
