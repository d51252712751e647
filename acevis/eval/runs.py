"""Evaluation runs read back from their folders, for comparisons across folders.

A *run* is one policy of one ``acevis eval`` folder: its episodes.csv rows and the loop settings
its config.json recorded (q_min, T_max, which grasp is executed). Labels are the policy name when
all runs come from one folder, else ``<folder name>/<policy>`` (the folder's full path where two
folders share a name).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from acevis.eval.metrics import SINGLE_VIEW_POLICIES
from acevis.eval.store import EpisodeStoreError, read_rows


class RunError(ValueError):
    """A folder that is not a readable evaluation, or a policy it does not hold."""


@dataclass
class Run:
    """One policy's episodes from one evaluation folder."""

    label: str
    folder: Path
    policy: str
    rows: list[dict[str, Any]]
    q_min: float
    """The q_min the episodes ran with (0 if the config does not say: then every threshold is
    treated as answerable; config.json of every acevis eval records it)."""
    t_max: int
    execute_grasp: str
    """'latest' or 'best-seen'."""
    single_view: bool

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


def load_runs(folders: Sequence[Path], policies: Sequence[str] | None = None) -> list[Run]:
    """Every (folder, policy) run, in folder order then the folder's policy order."""
    found: list[tuple[Path, str, list[dict[str, Any]], dict[str, Any], dict[str, Any]]] = []
    for folder in folders:
        csv_path = folder / "episodes.csv"
        if not csv_path.exists():
            raise RunError(f"{csv_path} does not exist (not an acevis eval output folder)")
        try:
            rows = read_rows(csv_path)
        except EpisodeStoreError as e:
            raise RunError(str(e)) from None
        saved, loop = _loop_config(folder)
        names = list(dict.fromkeys(str(r["policy"]) for r in rows))
        if policies:
            names = [p for p in names if p in policies]
        if not names:
            raise RunError(f"{csv_path}: no episodes" + (f" of {', '.join(policies)}" if policies else ""))
        for p in names:
            found.append((folder, p, [r for r in rows if r["policy"] == p], saved, loop))
    unique = list(dict.fromkeys(f.resolve() for f, *_ in found))
    multi = len(unique) > 1
    clash = len({f.name for f in unique}) < len(unique)
    runs = []
    for folder, p, rows, saved, loop in found:
        label = p if not multi else f"{folder if clash else folder.resolve().name}/{p}"
        sv = saved.get("single_view_policies")
        runs.append(Run(
            label=label, folder=folder, policy=p, rows=rows,
            q_min=float(loop.get("q_min", 0.0)), t_max=int(saved.get("t_max", loop.get("t_max", 8))),
            execute_grasp=str(loop.get("execute_grasp", "latest")),
            single_view=(p in sv) if sv is not None else p in SINGLE_VIEW_POLICIES,
        ))
    return runs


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
