"""Robot assets shipped with acevis (see ``panda/ATTRIBUTION.md``) and helpers to load them.

The URDFs reference their meshes by relative path, so they load offline from the installed
package. :func:`urdf_without_visuals` writes a copy without ``<visual>`` elements (absolute mesh
paths) for a robot that the cameras must not see, or a scene without a renderer.
"""

from __future__ import annotations

import functools
import hashlib
import re
import tempfile
from pathlib import Path

ASSET_DIR = Path(__file__).resolve().parent
PANDA_DIR = ASSET_DIR / "panda"
PANDA_URDF = PANDA_DIR / "panda.urdf"
"""Panda arm + hand (base ``panda_link0``, hand ``panda_hand``, fingers ``panda_leftfinger``/``panda_rightfinger``)."""
PANDA_HAND_URDF = PANDA_DIR / "panda_hand_floating.urdf"
"""The Panda hand on six virtual joints (x, y, z, rx, ry, rz) for floating-hand grasp trials."""


def _check(path: Path) -> Path:
    if not path.is_file():
        raise FileNotFoundError(f"acevis robot asset missing: {path} (reinstall acevis; package data "
                                f"must include *.urdf and *.obj)")
    return path


@functools.lru_cache(maxsize=8)
def urdf_without_visuals(urdf: Path) -> Path:
    """A copy of ``urdf`` with every ``<visual>`` removed and mesh paths made absolute (cached in
    the temp directory, keyed by content)."""
    text = _check(Path(urdf)).read_text()
    base = Path(urdf).parent
    text = re.sub(r"<visual>.*?</visual>", "", text, flags=re.S)
    text = re.sub(r'filename="(?!/)([^"]+)"', lambda m: f'filename="{(base / m.group(1)).as_posix()}"', text)
    digest = hashlib.sha1(text.encode()).hexdigest()[:12]
    out = Path(tempfile.gettempdir()) / f"acevis-{Path(urdf).stem}-novis-{digest}.urdf"
    if not out.is_file():
        tmp = out.with_suffix(".tmp")
        tmp.write_text(text)
        tmp.replace(out)
    return out


def robot_urdf(urdf: Path, visuals: bool) -> Path:
    """``urdf`` itself, or its visual-free copy."""
    return _check(Path(urdf)) if visuals else urdf_without_visuals(Path(urdf))
