"""Pictures of the hard scene families (``acevis scenes pictures``): one instance of each family,
rendered by the SAPIEN source from the arm's initial view (what the robot sees first) and from a
free camera on the side, each pixel coloured by what it shows (target red, fixtures brown, other
objects blue, table grey) and shaded by depth."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from acevis.core.figures import save_figure
from acevis.core.geometry import look_at

COLOURS = {"nothing": (1.0, 1.0, 1.0), "table": (0.78, 0.78, 0.76), "target": (0.85, 0.12, 0.1),
           "fixture": (0.55, 0.38, 0.22), "object": (0.2, 0.4, 0.8)}


def colour_frame(depth: NDArray[np.float32], labels: NDArray[np.int32], names: dict[int, str],
                 target: str) -> NDArray[np.float64]:
    """(H, W, 3) RGB in [0, 1]: each label's colour, darker with distance (the nearest 60 cm)."""
    from acevis.sim.hard_scenes import FIXTURE_PREFIX

    rgb = np.ones((*labels.shape, 3))
    for lab, name in names.items():
        kind = ("table" if name == "table" else "target" if name == target
                else "fixture" if name.startswith(FIXTURE_PREFIX) else "object")
        rgb[labels == lab] = COLOURS[kind]
    valid = depth > 0
    if valid.any():
        d0 = float(depth[valid].min())
        shade = np.clip(1.0 - (depth - d0) / 0.6, 0.45, 1.0)
        rgb[valid] *= shade[valid, None]
    return rgb


def family_pictures(out: Path, seed: int = 1_000_000, width: int = 320, height: int = 240) -> Path:
    """A PNG with one row per family: its first instance at or after ``seed`` from the initial view
    and from the front left (a free camera 0.55 m from the target, 30 deg above the table, 50 deg
    left of the robot's line of sight)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from acevis.sim import SimConfig, SimSource
    from acevis.sim.hard_scenes import FAMILIES, family_of

    src = SimSource(SimConfig(width=width, height=height, scenes="hard", noise=False, lift_height=0.05))
    fig, axes = plt.subplots(len(FAMILIES), 2, figsize=(7.2, 2.7 * len(FAMILIES)))
    try:
        for row, fam in enumerate(FAMILIES):
            s = next(k for k in range(seed, seed + len(FAMILIES)) if family_of("hard", k) == fam)
            setup = src.reset(s)
            target = str(setup.info["target"])
            c = setup.target_bbox.center
            el, az = np.radians(30), np.radians(180 - 50)
            side = look_at(c + 0.55 * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)]), c)
            for col, (T, what) in enumerate([(setup.T_world_cam0, "initial view"), (side, "front left")]):
                f = src.world.render(T, noise=False)
                ax = axes[row, col]
                ax.imshow(colour_frame(f.depth, f.labels, f.names, target))
                ax.set_axis_off()
                vis = f"; target {100 * float(setup.info['target_visible_fraction']):.0f} % visible" if col == 0 else ""
                ax.set_title(f"{fam} (seed {s}): {what}{vis}", fontsize=8)
        fig.suptitle("Hard scene families (red: target, brown: fixtures, blue: other objects)", fontsize=9)
        fig.tight_layout()
        save_figure(fig, out, dpi=110)
    finally:
        plt.close(fig)
        src.close()
    return out


__all__ = ["COLOURS", "colour_frame", "family_pictures"]
