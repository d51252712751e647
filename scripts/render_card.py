"""Render the ACE model card's Model-details and Versions tables from the files they describe.

    .venv/bin/python scripts/render_card.py [--check]

Model details: the shipped checkpoints themselves (acevis/core/model/weights/*.pt: size, parameter
count, sha256 checked against the ``.sha256`` beside each, the uncalibrated network's sha256 the
calibrated file embeds), the licence from pyproject.toml, and the shipped row of the versions ledger.

Versions: docs/history/versions.csv, one row per model version that was shipped or evaluated (its
sha256, name, ship date and commit, data, executed-grasp success on the calibration sets and the
ace-nbv SR in Table 1). That file is the record of the versions before today's; the row of the
shipped file (found by sha256) is checked against the data it comes from: its executed-grasp
success is the checkpoint's own calibration metadata, its Table-1 SR docs/results/table1/table.csv.
--check: exit 1 when a committed file differs from a fresh render.
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from render_common import markers, pct, shipped_round, with_block, write_or_check  # noqa: E402

from acevis.core.model.checkpoint import read_metadata  # noqa: E402

CARD = ROOT / "acevis" / "core" / "model" / "CARD.md"
WEIGHTS = ROOT / "acevis" / "core" / "model" / "weights"
VERSIONS = ROOT / "docs" / "history" / "versions.csv"
TABLE1 = ROOT / "docs" / "results" / "table1" / "table.csv"
HISTORY = "../../../docs/history/model-card-2026-12.md"
CHECKPOINTS = "../../../docs/history/checkpoints.md"
ABLATIONS = {"ace_nbv_no_nvs.pt": "w/o novel view synthesis", "ace_nbv_no_geo_ray.pt": "w/o C_geo and C_ray"}
DETAILS, VERSION_TABLE = markers("card-details", "render_card"), markers("card-versions", "render_card")
DATA = markers("card-data", "render_card")
LEDGER = ROOT / "checkpoints" / "rounds" / "ledger.jsonl"
V1 = "v1, 600 scenes (seeds 100000-100599, rendered at 160x120)"
"""The first training set, before the rounds of the ledger (`acevis datagen` + `acevis train`, 2026-12-13)."""


def file_sha256(path: Path) -> str:
    """The file's sha256, checked against the ``.sha256`` shipped beside it."""
    got = hashlib.sha256(path.read_bytes()).hexdigest()
    side = path.with_name(path.name + ".sha256")
    if side.exists() and side.read_text().split()[0] != got:
        raise SystemExit(f"render_card: {path} does not match {side}")
    return got


def parameters(path: Path) -> int:
    import torch

    state = torch.load(path, map_location="cpu", weights_only=True)["state_dict"]
    return sum(int(v.numel()) for v in state.values() if v.is_floating_point())


def versions() -> list[dict[str, str]]:
    with VERSIONS.open(newline="") as f:
        return list(csv.DictReader(f))


def shipped_row(rows: list[dict[str, str]], sha: str) -> dict[str, str]:
    hits = [r for r in rows if r["sha256"] == sha]
    if len(hits) != 1:
        raise SystemExit(f"render_card: {len(hits)} rows of {VERSIONS} have the shipped ace_nbv.pt's sha256 "
                         f"{sha[:12]}...: add its row (want one)")
    return hits[0]


def table1_ace_nbv() -> float:
    with TABLE1.open(newline="") as f:
        return float(next(r for r in csv.DictReader(f) if r["policy"] == "ace-nbv")["sr"])


def details_block(rows: list[dict[str, str]]) -> str:
    main = WEIGHTS / "ace_nbv.pt"
    sha = file_sha256(main)
    row = shipped_row(rows, sha)
    meta = read_metadata(main)["meta"]
    raw = str(meta.get("calibrated_from_sha256") or "")
    licence = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["license"]
    licence = licence if isinstance(licence, str) else licence.get("text", "")
    beside = ", ".join(f"`{name}` ({what}, `{file_sha256(WEIGHTS / name)[:12]}...`)" for name, what in ABLATIONS.items())
    lines = [
        "| | |", "|---|---|",
        f"| version | {row['version']} ({row['shipped']}, commit {row['commit']}) |",
        f"| file | `acevis/core/model/weights/ace_nbv.pt` ({main.stat().st_size / 1e6:.1f} MB, "
        f"{parameters(main) / 1e6:.2f} M parameters) |",
        f"| sha256 | `{sha}` (`ace_nbv.pt.sha256`" + (f"; uncalibrated network `{raw[:12]}...`)" if raw else ")") + " |",
        f"| beside it | the Table-1 ablations, trained and calibrated the same way: {beside} |",
        "| trained by | this project's own commands on its own simulated data, on 2-core CPUs (no GPU); no weights "
        "from the paper or elsewhere |",
        f"| licence | {licence}, as the rest of acevis (`pyproject.toml`) |",
        "| paper | Zhang et al., *Affordance-Driven Next-Best-View Planning for Robotic Grasping*, CoRL 2023 "
        "(citation below) |",
    ]
    return "\n".join([DETAILS[0], *lines, DETAILS[1]])


def versions_block(rows: list[dict[str, str]]) -> str:
    main = WEIGHTS / "ace_nbv.pt"
    sha = file_sha256(main)
    shipped = shipped_row(rows, sha)
    info = (read_metadata(main)["calibration"] or {}).get("info", {})
    live = {"executed_grasps": float(info["success_rate"]), "table1_ace_nbv": table1_ace_nbv()}
    scenes = f"{600 + sum(d['seeds'][1] - d['seeds'][0] + 1 for d in lineage()):,} scenes"
    if shipped["data"] != scenes:
        raise SystemExit(f"render_card: {VERSIONS}: the shipped row's data {shipped['data']!r} is not its lineage's {scenes!r}")
    for key, value in live.items():
        if abs(float(shipped[key]) - value) > 5e-4:
            raise SystemExit(f"render_card: {VERSIONS}: the shipped row's {key} {shipped[key]} is not its data's "
                             f"{value:.4f}: fix the row")
    out = ["| version | shipped | data | executed grasps (1,200 sets) | ace-nbv in Table 1 | sha256 | history |",
           "|---|---|---|---:|---:|---|---|"]
    for r in rows:
        bold = r is shipped
        grasps = f"{pct(float(r['executed_grasps']))} (views to {r['executed_views']} deg)" if r["executed_grasps"] else ""
        sr = pct(float(r["table1_ace_nbv"])) if r["table1_ace_nbv"] else ""
        name, sr = (f"**{r['version']}**", f"**{sr}**") if bold else (r["version"], sr)
        when = f"{r['shipped']}, {r['commit']}" if r["shipped"] else ""
        link = (f"[page]({r['history']})" if r["history"].endswith(".md") else f"[section]({HISTORY}#{r['history']})"
                if r["history"] else "")
        out.append(f"| {name} | {when} | {r['data']} | {grasps} | {sr} | `{r['sha256'][:12]}` | {link} |")
    out += ["", f"Older files: git history at the commits above; every round checkpoint: [checkpoints.md]({CHECKPOINTS})."]
    return "\n".join([VERSION_TABLE[0], *out, VERSION_TABLE[1]])


def lineage() -> list[dict]:
    """The ledger lines of the shipped full model's rounds, first to last: the shipped round
    (:func:`render_common.shipped_round`), then each round's ``init`` back to the v1 weights."""
    import json

    lines = [json.loads(ln) for ln in LEDGER.read_text().splitlines() if ln.strip()]
    full = {d["checkpoint"]: d for d in lines if d.get("variant", "ace_nbv") == "ace_nbv"}
    chain = [shipped_round("render_card")]
    while chain[-1]["init"] in full:
        chain.append(full[chain[-1]["init"]])
    return chain[::-1]


def data_block() -> str:
    from render_common import wrap_text

    chain = lineage()
    summary = read_metadata(WEIGHTS / "ace_nbv.pt")["meta"]["data_summary"]
    scenes = [d["seeds"][1] - d["seeds"][0] + 1 for d in chain]
    rounds = "; ".join(f"round {d['round']}, {n:,} ({d['seeds'][0]}-{d['seeds'][1]}"
                       + (", labels that push through approach contacts as the arm does" if d.get("approach_contact") == "push"
                          else "") + ")" for d, n in zip(chain, scenes, strict=True))
    cal = (read_metadata(WEIGHTS / "ace_nbv.pt")["calibration"] or {}).get("info", {}).get("config", {})
    text = (f"Simulated packed clutter (SAPIEN, 4-8 objects: boxes, cylinders, convex hulls), each grasp labelled "
            f"by a physics trial of a floating Panda hand (`acevis datagen`). {600 + sum(scenes):,} scenes along the "
            f"shipped model's lineage, each round fine-tuning the last: {V1}; then datagen v2 (640x480 with the "
            f"evaluation's noise model, views to 60 deg, the inference centre sampler, four observe/grasp pair types, "
            f"[ledger](../../../checkpoints/rounds/ledger.jsonl)): {rounds}. The last round: {summary['grasps']:,} "
            f"labels, {100 * summary['positive_rate']:.1f} % positive. Shards are deterministic, so the data is "
            f"regenerated rather than kept. Calibration used {cal.get('scenes', 300)} further scenes "
            f"({cal.get('seed', 500000)}-{cal.get('seed', 500000) + cal.get('scenes', 300) - 1}); evaluation uses "
            f"seeds from 1000000. None overlap.")
    return "\n".join([DATA[0], *wrap_text(text), DATA[1]])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--check", action="store_true", help="fail when the committed files differ from a fresh render")
    args = ap.parse_args()
    rows = versions()
    text: str | None = CARD.read_text()
    for (start, end), block in ((DETAILS, details_block(rows)), (DATA, data_block()),
                                (VERSION_TABLE, versions_block(rows))):
        assert text is not None
        text = with_block(text, start, end, block)
        if text is None:
            print(f"render_card: {CARD} has no {start} ... {end} block", file=sys.stderr)
            return 2
    assert text is not None
    return write_or_check("render_card", [(CARD, text)], args.check)


if __name__ == "__main__":
    raise SystemExit(main())
