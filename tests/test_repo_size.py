"""The tracked tree stays lean: under 30 MB in all and no file over 5 MB (issue 30). Superseded
checkpoints and per-episode CSVs leave the tree with their sha256 in docs/history/checkpoints.md;
the shipped weights are 2.7-3.1 MB each, so none needs an exception today."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
TREE_LIMIT = 30_000_000  # bytes, as `git ls-files -z | xargs -0 du -cb` counts them
FILE_LIMIT = 5_000_000
# Tracked files allowed over FILE_LIMIT (still counted in the tree): the shipped weights, if one ever grows past it.
OVER_FILE_LIMIT_ALLOWED: frozenset[str] = frozenset()


def _tracked_sizes() -> dict[str, int]:
    if shutil.which("git") is None:
        pytest.skip("git is not installed")
    top = subprocess.run(["git", "rev-parse", "--show-toplevel"], cwd=ROOT, capture_output=True, text=True)
    if top.returncode != 0 or Path(top.stdout.strip()).resolve() != ROOT:
        pytest.skip("not inside a git checkout of acevis")
    out = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True)
    sizes = {}
    for name in out.stdout.decode().split("\0"):
        p = ROOT / name
        if name and p.is_file() and not p.is_symlink():  # a tracked file deleted in the work tree counts nothing
            sizes[name] = p.stat().st_size
    return sizes


def _mb(n: int) -> str:
    return f"{n / 1e6:.2f} MB"


def test_tracked_tree_is_under_30_mb_and_no_file_over_5_mb():
    sizes = _tracked_sizes()
    assert sizes, "git ls-files listed no files"
    big = {f: s for f, s in sizes.items() if s > FILE_LIMIT and f not in OVER_FILE_LIMIT_ALLOWED}
    assert not big, f"tracked files over {_mb(FILE_LIMIT)} (keep them out of git, their sha256 in docs/history/checkpoints.md): " + \
        ", ".join(f"{f} ({_mb(s)})" for f, s in sorted(big.items(), key=lambda kv: -kv[1]))
    total = sum(sizes.values())
    largest = sorted(sizes.items(), key=lambda kv: -kv[1])[:10]
    assert total < TREE_LIMIT, f"the tracked tree is {_mb(total)} ({total:,} bytes), over {_mb(TREE_LIMIT)}; the largest files: " + \
        ", ".join(f"{f} ({_mb(s)})" for f, s in largest)
