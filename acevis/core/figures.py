"""Saving matplotlib figures as the repository keeps them: a PNG is written as a 256-colour palette
image (plots have few colours; about a third of the bytes of matplotlib's RGBA PNG, with no visible
change), any other suffix as matplotlib writes it."""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any


def save_figure(fig: Any, path: str | Path, dpi: float | None = None) -> Path:
    """Write ``fig`` (a matplotlib Figure) to ``path``; a ``.png`` is palette-quantised, losslessly
    compressed. Returns the path."""
    path = Path(path)
    if path.suffix.lower() != ".png":
        fig.savefig(path, dpi=dpi) if dpi is not None else fig.savefig(path)
        return path
    from PIL import Image

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi) if dpi is not None else fig.savefig(buf, format="png")
    buf.seek(0)
    with Image.open(buf) as im:
        small = im.convert("RGB").quantize(colors=256, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE)
    small.save(path, format="PNG", optimize=True)
    return path
