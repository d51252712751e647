"""Running the physics oracle (:mod:`acevis.train.oracle`) over many instances, resumably, and its
per-family report (the work of ``acevis scenes check``).

``OUT/oracle.csv`` holds one row per instance (seed, family, any, top_down, per-ring successes and
tries); a rerun skips the seeds already there, so a killed check continues. ``OUT/oracle.md`` is
rendered from it: per family, the share of instances with any successful target grasp and with
one from above (<= 15 deg), Wilson 95 % intervals, against the issue's bars (>= 90 %, <= 30 %).
"""

from __future__ import annotations

import csv
import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from acevis.train.oracle import ORACLE_POLAR_DEG, TOP_DOWN_MAX_DEG

ANY_BAR = 0.90
"""A family counts when the oracle finds a target grasp in at least this share of instances."""
TOP_DOWN_BAR = 0.30
"""... and a top-down one in at most this share."""
COLUMNS = ["seed", "family", "any", "top_down", "trials", "seconds",
           *[f"{k}_{p:g}" for p in ORACLE_POLAR_DEG for k in ("ok", "n")]]


@dataclass
class OracleSpec:
    """What an oracle worker needs (picklable, :mod:`acevis.executors`)."""

    scenes: str
    lift_height: float = 0.05
    width: int = 160
    height: int = 120
    torch_threads: int = 1

    def make_worker(self) -> OracleWorker:
        return OracleWorker(self)


class OracleWorker:
    """One SAPIEN source + labeller checking instances: ``run(seed)`` -> the CSV row."""

    def __init__(self, spec: OracleSpec) -> None:
        from acevis.sim.config import SimConfig
        from acevis.train.oracle import GraspOracle

        self.oracle = GraspOracle(SimConfig(width=spec.width, height=spec.height, scenes=spec.scenes,
                                            lift_height=spec.lift_height))

    def run(self, seed: int) -> dict[str, Any]:
        return self.oracle.check(int(seed)).row()

    def close(self) -> None:
        self.oracle.close()


def read_oracle_rows(path: Path) -> list[dict[str, str]]:
    """The complete rows of an oracle.csv (a torn last line is ignored)."""
    if not path.exists():
        return []
    text = path.read_text()
    if text and not text.endswith("\n"):
        text = text[: text.rfind("\n") + 1]
    return [r for r in csv.DictReader(text.splitlines()) if r.get("seed")]


def run_oracle(scenes: str, seeds: Sequence[int], out: Path, lift_height: float = 0.05, workers: int = 2,
               progress: bool = True) -> None:
    """Check every seed of ``seeds`` not yet in ``out/oracle.csv`` (appended as they finish)."""
    meta = {"scenes": scenes, "lift_height": lift_height, "polar_deg": list(ORACLE_POLAR_DEG),
            "top_down_max_deg": TOP_DOWN_MAX_DEG}
    append_rows(OracleSpec(scenes, lift_height), seeds, Path(out), "oracle", COLUMNS, meta, workers, progress,
                desc="oracle instances")


def append_rows(spec: Any, seeds: Sequence[int], out: Path, name: str, columns: list[str], meta: dict[str, Any],
                workers: int, progress: bool, desc: str) -> None:
    """The resumable loop of a per-instance check: ``spec.make_worker().run(seed)`` (a row or a list of
    rows) for every seed not yet in ``out/NAME.csv``, appended as each instance finishes; ``out/NAME.json``
    keeps ``meta`` and refuses a folder checked with other settings."""
    from tqdm import tqdm

    from acevis.executors import InlineExecutor, ProcessExecutor

    out.mkdir(parents=True, exist_ok=True)
    path = out / f"{name}.csv"
    meta_path = out / f"{name}.json"
    if meta_path.exists() and json.loads(meta_path.read_text()) != meta:
        raise ValueError(f"{out} holds a check with other settings ({meta_path}); use another --out")
    meta_path.write_text(json.dumps(meta, indent=1))
    done = {int(r["seed"]) for r in read_oracle_rows(path)}
    todo = [int(s) for s in seeds if int(s) not in done]
    ex: Any = InlineExecutor(spec) if workers <= 0 else ProcessExecutor(spec, min(workers, max(1, len(todo))))
    write_header = not path.exists() or path.stat().st_size == 0
    with path.open("a", newline="") as f, tqdm(total=len(todo), desc=desc, unit="scene",
                                                disable=not progress, dynamic_ncols=True) as bar:
        w = csv.DictWriter(f, fieldnames=columns, extrasaction="ignore")
        if write_header:
            w.writeheader()
        try:
            for _seed, result in ex.run(todo):
                w.writerows(result if isinstance(result, list) else [result])
                f.flush()
                bar.update(1)
        except BaseException:
            ex.close(cancel=True)
            raise
        else:
            ex.close()


def write_oracle_report(out: Path) -> Path:
    """``out/oracle.md`` from ``out/oracle.csv`` (see module docstring); returns its path."""
    out = Path(out)
    md = out / "oracle.md"
    md.write_text(oracle_report(read_oracle_rows(out / "oracle.csv")))
    return md


@dataclass(frozen=True)
class FamilyCheck:
    """One family's oracle result: ``n`` instances, how many have any / a top-down grasp, and
    whether it passes both bars."""

    family: str
    n: int
    any: int
    top_down: int

    @property
    def passes(self) -> bool:
        return self.any / self.n >= ANY_BAR and self.top_down / self.n <= TOP_DOWN_BAR


def family_checks(rows: list[dict[str, str]]) -> list[FamilyCheck]:
    """Per family present in ``rows`` (of an oracle.csv), in :data:`~acevis.sim.hard_scenes.FAMILIES` order."""
    from acevis.sim.hard_scenes import FAMILIES

    out = []
    for fam in FAMILIES:
        fr = [r for r in rows if r["family"] == fam]
        if fr:
            out.append(FamilyCheck(fam, len(fr), sum(int(r["any"]) for r in fr), sum(int(r["top_down"]) for r in fr)))
    return out


def oracle_report(rows: list[dict[str, str]]) -> str:
    """The markdown of :func:`write_oracle_report` for ``rows`` of an oracle.csv."""
    from acevis.eval.metrics import wilson

    lines = [f"# Physics oracle on the hard scene families ({len(rows)} instances)\n",
             "Each instance is what `acevis eval` gets for its seed; the datagen labeller's grasp trials "
             f"(floating hand) from rings {', '.join(f'{p:g}' for p in ORACLE_POLAR_DEG)} deg from vertical. "
             f"'top-down': a successful grasp from a ring <= {TOP_DOWN_MAX_DEG:g} deg. Bars: any >= "
             f"{100 * ANY_BAR:.0f} %, top-down <= {100 * TOP_DOWN_BAR:.0f} %. Wilson 95 % intervals.\n",
             "| family | instances | any grasp | top-down grasp | counts | successful centres by ring (deg: of tried) |",
             "|---|---:|---:|---:|---|---|"]
    for c in family_checks(rows):
        fr = [r for r in rows if r["family"] == c.family]
        a, t = wilson(c.any, c.n), wilson(c.top_down, c.n)
        rings = ", ".join(f"{p:g}: {sum(int(r.get(f'ok_{p:g}') or 0) for r in fr)}/"
                          f"{sum(int(r.get(f'n_{p:g}') or 0) for r in fr)}" for p in ORACLE_POLAR_DEG)
        lines.append(f"| {c.family} | {c.n} | {100 * a.value:.1f} % [{100 * a.lo:.1f}, {100 * a.hi:.1f}] | "
                     f"{100 * t.value:.1f} % [{100 * t.lo:.1f}, {100 * t.hi:.1f}] | {'yes' if c.passes else 'NO'} | {rings} |")
    return "\n".join(lines) + "\n"


__all__ = ["ANY_BAR", "COLUMNS", "TOP_DOWN_BAR", "FamilyCheck", "OracleSpec", "family_checks", "OracleWorker", "oracle_report", "read_oracle_rows",
           "append_rows", "run_oracle", "write_oracle_report"]
