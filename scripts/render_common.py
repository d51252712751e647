"""What the render scripts share: put a rendered block between its markers, and write the rendered
files or (``--check``) say which committed ones are stale."""

from __future__ import annotations

import argparse
import re
import sys
from collections.abc import Callable
from pathlib import Path


def with_block(text: str, start: str, end: str, block: str) -> str | None:
    """``text`` with what lies from ``start`` to ``end`` (markers included) replaced by ``block``;
    None when a marker is missing."""
    if start not in text or end not in text:
        return None
    return text[: text.index(start)] + block + text[text.index(end) + len(end):]


def markers(name: str, script: str) -> tuple[str, str]:
    """The start and end markers of block ``name`` that ``scripts/SCRIPT.py`` renders."""
    return f"<!-- {name}:start (scripts/{script}.py) -->", f"<!-- {name}:end -->"


MARKER = re.compile(r"<!-- ([\w.-]+):start\b[^>]*-->")


def where_differs(committed: str, wanted: str) -> str:
    """Which rendered blocks (``<!-- NAME:start ... -->`` to ``<!-- NAME:end -->``) of a page differ, and
    the first line that does: what ``--check`` says of a stale file."""
    def blocks(text: str) -> dict[str, str]:
        out = {}
        for m in MARKER.finditer(text):
            end = text.find(f"<!-- {m[1]}:end -->", m.end())
            out[m[1]] = text[m.end():end] if end >= 0 else text[m.end():]
        return out

    old, new = blocks(committed), blocks(wanted)
    names = [k for k in new if old.get(k) != new[k]]
    a, b = committed.splitlines(), wanted.splitlines()
    i = next((i for i, (x, y) in enumerate(zip(a, b, strict=False)) if x != y), min(len(a), len(b)))
    x, y = (a[i] if i < len(a) else "(end of file)"), (b[i] if i < len(b) else "(end of file)")
    j = next((j for j, (u, v) in enumerate(zip(x, y, strict=False)) if u != v), min(len(x), len(y)))
    lo = max(0, j - 40)
    line = f"line {i + 1}, column {j + 1}: committed {x[lo:j + 60]!r}, rendered {y[lo:j + 60]!r}"
    return (f"block {', '.join(names)}" if names else "outside the rendered blocks" if new else "the page") + f"; {line}"


def write_or_check(name: str, wanted: list[tuple[Path, str]], check: bool) -> int:
    """Write every ``(path, text)``, or with ``check`` return 1 naming those whose committed text differs
    (each with the block and the first line that differ)."""
    if check:
        stale = [(p, want) for p, want in wanted if not p.exists() or p.read_text() != want]
        for p, want in stale:
            what = where_differs(p.read_text(), want) if p.exists() else "missing"
            print(f"{name}: stale: {p}: {what}", file=sys.stderr)
        if stale:
            print(f"{name}: the committed pages disagree with their data: run scripts/{name}.py", file=sys.stderr)
            return 1
        return 0
    for p, text in wanted:
        p.write_text(text)
    print(f"{name}: wrote " + ", ".join(str(p) for p, _ in wanted))
    return 0


def page_and_readme_main(name: str, doc: str | None, render: Callable[[], tuple[str, str]], page: Path, readme: Path,
                         start: str, end: str) -> int:
    """The ``main`` of a script that renders one results page and one README block."""
    ap = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--check", action="store_true", help="fail when the committed files differ from a fresh render")
    args = ap.parse_args()
    text, block = render()
    new_readme = with_block(readme.read_text(), start, end, block)
    if new_readme is None:
        print(f"{name}: {readme} has no {start} ... {end} block", file=sys.stderr)
        return 2
    return write_or_check(name, [(page, text), (readme, new_readme)], args.check)


def pct(x: float, missing: str = "N/A") -> str:
    """A share as the pages print it, ``0.1234`` -> ``12.3 %`` (NaN: ``missing``)."""
    return missing if x != x else f"{100 * x:.1f} %"


def wrap_text(text: str, width: int = 100) -> list[str]:
    """A paragraph as the pages wrap it (at most ``width`` characters a line, words unbroken)."""
    import textwrap

    return textwrap.wrap(text, width, break_long_words=False, break_on_hyphens=False)


def checkpoints_used(rows: list[dict]) -> str:
    """Which checkpoints a run's episodes used (their ``checkpoint_hash``), each named by
    docs/history/versions.csv or as a shipped file, and whether it is the one that ships now."""
    import csv

    root = Path(__file__).resolve().parent.parent
    shipped = {}
    for side in [*(root / "acevis" / "core" / "model" / "weights").glob("*.pt.sha256"),
                 *(root / "acevis" / "core" / "grasp6d" / "weights").glob("*.pt.sha256")]:
        shipped[side.read_text().split()[0]] = side.name.removesuffix(".sha256")
    with (root / "docs" / "history" / "versions.csv").open(newline="") as f:
        names = {r["sha256"]: r["version"] for r in csv.DictReader(f)}
    used: dict[str, list[str]] = {}
    for r in rows:
        h = str(r.get("checkpoint_hash") or "")
        if h:
            used.setdefault(h, [])
            if r["policy"] not in used[h]:
                used[h].append(r["policy"])
    parts = []
    for h, pols in used.items():
        full = next((k for k in {**shipped, **names} if k.startswith(h)), h)
        listed = [ln for ln in (root / "docs" / "history" / "checkpoints.md").read_text().splitlines()
                  if h in ln and ln.startswith("| `")]
        what = (f"`{shipped[full]}`, shipped" if full in shipped else
                f"{names[full]}, not the shipped one" if full in names else
                f"`{listed[0].split('`')[1]}`, not the shipped one" if listed else "not a shipped checkpoint")
        parts.append(f"{', '.join(pols)}: `{h[:12]}` ({what})")
    return "; ".join(parts) if parts else "no learned checkpoint"


def shipped_round(script: str) -> dict:
    """The ledger line (checkpoints/rounds/ledger.jsonl) of the shipped full model: the one whose data hash,
    step, starting checkpoint and validation AUC are those acevis/core/model/weights/ace_nbv.pt embeds."""
    import json

    from acevis.core.model.checkpoint import read_metadata

    root = Path(__file__).resolve().parent.parent
    ledger = root / "checkpoints" / "rounds" / "ledger.jsonl"
    meta = read_metadata(root / "acevis" / "core" / "model" / "weights" / "ace_nbv.pt")["meta"]
    key = (meta.get("data_hash"), meta.get("step"), (meta.get("train_config") or {}).get("init_from"),
           (meta.get("metrics") or {}).get("auc"))
    lines = [json.loads(line) for line in ledger.read_text().splitlines() if line.strip()]
    hits = [d for d in lines if d.get("variant", "ace_nbv") == "ace_nbv"
            and (d.get("data_hash"), d.get("step"), d.get("init"), d.get("val_auc")) == key]
    if len(hits) != 1:
        raise SystemExit(f"{script}: {len(hits)} lines of {ledger} match the shipped ace_nbv.pt "
                         f"(data hash {str(key[0])[:12]}..., step {key[1]}, from {key[2]}): want one")
    return hits[0]


def run_minutes(cfg: dict) -> float:
    """Wall time of every run that wrote an eval folder (its config.json; a resumed run adds its own)."""
    return sum(float(r.get("wall_time_s") or 0.0) for r in cfg.get("runs", [])) / 60


def run_workers(cfg: dict) -> str:
    """``"2 workers"``, ``"1 worker"`` or ``"1-2 workers"``: what the runs into an eval folder used."""
    n = sorted({int(r.get("workers") or 0) for r in cfg.get("runs", [])} or {int(cfg.get("workers") or 0)})
    text = f"{n[0]}" if len(n) == 1 else f"{n[0]}-{n[-1]}"
    return f"{text} worker{'s' if n[-1] != 1 else ''}"


def run_hardware(script: str, cfgs: list[dict]) -> str:
    """``"2 cores (AMD EPYC)"``: the one kind of machine the runs of these eval folders' config.json ran on."""
    hw = {(r["hardware"].get("cpus"), r["hardware"].get("cpu")) for c in cfgs for r in c.get("runs", [])
          if r.get("hardware")}
    if len(hw) != 1:
        raise SystemExit(f"{script}: the runs ran on {len(hw)} kinds of machine: {sorted(hw, key=str)}")
    cpus, cpu = hw.pop()
    return f"{cpus} cores ({cpu})"
