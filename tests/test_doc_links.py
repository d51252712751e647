"""Every relative link in the tracked Markdown (README, docs/, the model cards) points at a file that
exists, and a link's #anchor at a heading of that file (GitHub's anchor rule): a newcomer following
the front door never lands on a 404."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
LINK = re.compile(r"(?<!!)\[[^\]]*\]\(([^)\s]+)\)")
HEADING = re.compile(r"^#{1,6}\s+(.*?)\s*$", re.M)


def tracked_markdown() -> list[Path]:
    try:
        out = subprocess.run(["git", "ls-files", "*.md"], cwd=ROOT, capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout")
    return [ROOT / p for p in out.split() if (ROOT / p).is_file()]


def anchor(heading: str) -> str:
    """GitHub's heading anchor: lower case, markup and punctuation dropped, spaces to '-'."""
    text = re.sub(r"`|\*\*|\*|\[([^\]]*)\]\([^)]*\)", r"\1", heading).strip().lower()
    return re.sub(r"[^\w\- ]", "", text).replace(" ", "-")


def anchors(path: Path) -> set[str]:
    text = re.sub(r"```.*?```", "", path.read_text(), flags=re.S)
    seen: dict[str, int] = {}
    out = set()
    for h in HEADING.findall(text):
        a = anchor(h)
        n = seen.get(a, 0)
        seen[a] = n + 1
        out.add(a if n == 0 else f"{a}-{n}")
    return out


def test_anchor_rule_matches_github():
    assert anchor("Shipped: round 1 calibrated on views to 60 deg (2026-12-22)") == \
        "shipped-round-1-calibrated-on-views-to-60-deg-2026-12-22"
    assert anchor("Training (`acevis train`)") == "training-acevis-train"


def test_relative_links_resolve():
    broken = []
    for md in tracked_markdown():
        text = re.sub(r"```.*?```", "", md.read_text(), flags=re.S)
        for target in LINK.findall(text):
            if re.match(r"^[a-z]+:", target) or target.startswith("<"):
                continue  # http(s), mailto: not checked offline
            path, _, frag = target.partition("#")
            dest = (md.parent / path).resolve() if path else md
            if not dest.exists():
                broken.append(f"{md.relative_to(ROOT)}: {target} (no such file)")
            elif frag and dest.suffix == ".md" and frag not in anchors(dest):
                broken.append(f"{md.relative_to(ROOT)}: {target} (no heading #{frag} in {dest.name})")
    assert not broken, "broken links:\n" + "\n".join(broken)
