"""The arm check as one picture (``OUT/arm_check.png``, written beside ``arm_check.md``): per approach
tilt, a grasp exists (the ring's oracle and, with ``--view-oracle``, the model's own view's), and the
arm's success with the model's best grasp; with ``--oracle-from`` the model it was compared with on the
same views too, dashed. Wilson 95 % bands."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import NamedTuple, Protocol

import numpy as np

from acevis.core.figures import save_figure


class TiltSeries(NamedTuple):
    """One line of the picture: ``label``, its ``kind`` ('oracle': from the ring, 'view': from the
    model's view, 'arm': the arm with the model's grasp), per ``rings`` (deg) the share ``value`` and
    its Wilson band ``lo``/``hi`` (fractions), drawn ``dashed`` (the reference model) or not."""

    label: str
    kind: str
    rings: list[float]
    value: list[float]
    lo: list[float]
    hi: list[float]
    dashed: bool = False


class TiltCounts(Protocol):
    """What a line needs of one ring of the report (:class:`acevis.train.arm_check.TiltRow` has it)."""

    @property
    def ring(self) -> float: ...
    @property
    def instances(self) -> int: ...
    @property
    def with_grasp(self) -> int: ...
    @property
    def model_arm(self) -> int: ...
    @property
    def view_n(self) -> int: ...
    @property
    def view_with(self) -> int: ...


def tilt_series(tilts: Sequence[TiltCounts], reference: Sequence[TiltCounts] | None = None,
                reference_name: str = "reference") -> list[TiltSeries]:
    """The picture's lines for the rings ``tilts`` of an arm check (``tilt_rows`` of its CSV), and the
    model leg of ``reference`` (another check's rings, the same instances): shares over all instances
    per ring, as the report's tables."""
    from acevis.eval.metrics import wilson

    def line(label: str, kind: str, counts: list[tuple[float, int, int]], dashed: bool = False) -> TiltSeries:
        ws = [wilson(k, n) for _, k, n in counts]
        return TiltSeries(label, kind, [r for r, _, _ in counts], [w.value for w in ws], [w.lo for w in ws],
                          [w.hi for w in ws], dashed)

    out = [line("a grasp exists from the ring (oracle)", "oracle", [(t.ring, t.with_grasp, t.instances) for t in tilts])]
    if any(t.view_n for t in tilts):
        out.append(line("a grasp exists from the model's view", "view", [(t.ring, t.view_with, t.instances) for t in tilts]))
    out.append(line("arm lifts with the model's best grasp", "arm", [(t.ring, t.model_arm, t.instances) for t in tilts]))
    if reference is not None:
        ref = reference
        if any(t.view_n for t in ref):
            out.append(line(f"{reference_name}: a grasp from its view", "view", [(t.ring, t.view_with, t.instances) for t in ref],
                            dashed=True))
        out.append(line(f"{reference_name}: arm lifts", "arm", [(t.ring, t.model_arm, t.instances) for t in ref], dashed=True))
    return out


def plot_tilts(series: list[TiltSeries], path: str | Path, title: str) -> Path:
    """The lines of :func:`tilt_series` against tilt, in percent; PNG at ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    colours = {"oracle": "0.45", "view": "C0", "arm": "C3"}
    for s in series:
        x = np.asarray(s.rings)
        ax.plot(x, 100 * np.asarray(s.value), color=colours[s.kind], ls="--" if s.dashed else "-", marker="o", ms=4,
                lw=1.0 if s.dashed else 1.8, label=s.label)
        if not s.dashed:
            ax.fill_between(x, 100 * np.asarray(s.lo), 100 * np.asarray(s.hi), color=colours[s.kind], alpha=0.12, lw=0)
    ax.set_xlabel("approach tilt of the grasp view (deg from straight down)")
    ax.set_ylabel("% of instances (95 % Wilson band)")
    ax.set_xticks(sorted({r for s in series for r in s.rings}))
    ax.set_ylim(0, 102)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="lower left")
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    out = Path(path)
    save_figure(fig, out, dpi=110)
    plt.close(fig)
    return out


__all__ = ["TiltSeries", "plot_tilts", "tilt_series"]
