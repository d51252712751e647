"""Parsers of command-line option values that need a layer above :mod:`acevis.config` (which
imports nothing from acevis): shared by the subcommands."""

from __future__ import annotations

from typing import TYPE_CHECKING

from acevis.config import ConfigError

if TYPE_CHECKING:
    from acevis.core.geometry import Bbox


def parse_bbox(text: str, option: str = "--bbox") -> Bbox:
    """The command-line option ``option``'s target box, ``x0,y0,z0,x1,y1,z1`` in metres (base
    frame), as a :class:`acevis.core.geometry.Bbox`; :class:`ConfigError`, one line naming the
    option and the value, when it is not six numbers or not a box (upper <= lower on an axis)."""
    from acevis.core.geometry import Bbox

    try:
        return Bbox.parse(text)
    except ValueError as e:
        msg = " ".join(str(e).split())
        if repr(text) not in msg:
            msg = f"{msg} (got {text!r})"
        raise ConfigError(f"{option}: {msg}") from e
