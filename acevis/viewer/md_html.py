"""Markdown as the evaluation writes it (``table.md``: headings, paragraphs, pipe tables) as HTML
with real tables: one row per line, cells never wrapped, the table as wide as its content (the
panel scrolls sideways), numbers right-aligned. Only that subset of markdown is understood; any
other line is shown as escaped text."""

from __future__ import annotations

import html
import re

_NUMERIC = re.compile(r"^[\s\-+–]*[0-9.]+")
TABLE_STYLE = ("border-collapse:collapse;white-space:nowrap;font-size:12px;font-variant-numeric:tabular-nums;"
               "margin:4px 0 12px 0")
CELL_STYLE = "padding:2px 8px;border-bottom:1px solid #e3e3e3"


def _cells(line: str) -> list[str]:
    return [c.strip() for c in line.strip().strip("|").split("|")]


def _inline(text: str) -> str:
    t = html.escape(text)
    t = re.sub(r"\*\*(.+?)\*\*", r"<b>\1</b>", t)
    t = re.sub(r"`(.+?)`", r"<code>\1</code>", t)
    return t


def _table(lines: list[str]) -> str:
    head = _cells(lines[0])
    body = [_cells(x) for x in lines[2:]] if len(lines) > 1 and set(lines[1].replace("|", "").strip()) <= set("-: ") \
        else [_cells(x) for x in lines[1:]]
    th = "".join(f'<th style="{CELL_STYLE};text-align:left">{_inline(h)}</th>' for h in head)
    rows = []
    for r in body:
        tds = "".join(f'<td style="{CELL_STYLE};text-align:{"right" if _NUMERIC.match(c) and i else "left"}">'
                      f"{_inline(c)}</td>" for i, c in enumerate(r))
        rows.append(f"<tr>{tds}</tr>")
    return (f'<div style="overflow-x:auto"><table style="{TABLE_STYLE}"><thead><tr>{th}</tr></thead>'
            f"<tbody>{''.join(rows)}</tbody></table></div>")


def markdown_html(md: str) -> str:
    """``md`` (see module docstring) as HTML."""
    out: list[str] = []
    lines = md.splitlines()
    i = 0
    while i < len(lines):
        line = lines[i]
        if line.lstrip().startswith("|"):
            block = []
            while i < len(lines) and lines[i].lstrip().startswith("|"):
                block.append(lines[i])
                i += 1
            out.append(_table(block))
            continue
        if m := re.match(r"^(#{1,4})\s+(.*)$", line):
            level = min(len(m.group(1)) + 2, 6)
            out.append(f"<h{level} style=\"margin:10px 0 4px 0\">{_inline(m.group(2))}</h{level}>")
        elif line.strip():
            out.append(f'<p style="margin:2px 0">{_inline(line)}</p>')
        i += 1
    return "".join(out)


def table_rows(html_text: str) -> int:
    """How many body rows the tables of ``html_text`` have (tests)."""
    return html_text.count("<tr>") - html_text.count("<thead><tr>")
