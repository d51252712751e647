"""What the render scripts share: put a rendered block between its markers, and write the rendered
files or (``--check``) say which committed ones are stale."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path


def with_block(text: str, start: str, end: str, block: str) -> str | None:
    """``text`` with what lies from ``start`` to ``end`` (markers included) replaced by ``block``;
    None when a marker is missing."""
    if start not in text or end not in text:
        return None
    return text[: text.index(start)] + block + text[text.index(end) + len(end):]


def write_or_check(name: str, wanted: list[tuple[Path, str]], check: bool) -> int:
    """Write every ``(path, text)``, or with ``check`` return 1 naming those whose committed text differs."""
    if check:
        stale = [str(p) for p, want in wanted if not p.exists() or p.read_text() != want]
        if stale:
            print(f"{name}: stale: " + ", ".join(stale) + f" (run scripts/{name}.py)", file=sys.stderr)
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
