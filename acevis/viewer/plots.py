"""The Plot tab: what the run recorded over the steps, one y-axis per chart (uPlot).

* quality: best current grasp quality, the stopping threshold q_max, and the chosen view's score
  (on the same 0..1 axis when the policy's score is a quality; otherwise divided by its largest
  value, and the legend says by what);
* candidate scores: the lowest, median and highest reachable candidate score and the chosen one;
* stage times: observe, integrate, detect, plan per step (milliseconds);
* grasps: how many grasps the detector returned per step, and how many reach q_min.

Every chart marks the step on screen (a large point on its first curve). The values are computed
by :func:`episode_series` (pure numpy, tested without a browser).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from acevis.viewer.legends import score_unit
from acevis.viewer.status import loop_setting

STAGES = ("observe", "integrate", "detect", "plan")
"""The loop's stage timings (``StepRecord.timings``), in the order they run."""


@dataclass
class EpisodeSeries:
    """Per-step arrays (length = steps; NaN where a step has no value) and how the score curve is
    scaled: ``score_scale`` (1 when the scores are qualities)."""

    x: NDArray[np.float64]
    best_quality: NDArray[np.float64]
    q_max: float
    q_min: float
    chosen: NDArray[np.float64]
    score_scale: float
    cand_min: NDArray[np.float64]
    cand_median: NDArray[np.float64]
    cand_max: NDArray[np.float64]
    stage_ms: dict[str, NDArray[np.float64]] = field(default_factory=dict)
    n_grasps: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    n_good: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    unit: str = ""


def episode_series(ep: Any) -> EpisodeSeries:
    """The curves of episode ``ep`` (a :class:`~acevis.viewer.episodes.ViewerEpisode`)."""
    steps = ep.steps
    n = len(steps)
    x = np.arange(n, dtype=np.float64)
    q = np.array([s.best_quality for s in steps], np.float64)
    chosen = np.array([s.chosen_view.score if s.chosen_view is not None else np.nan for s in steps], np.float64)
    lo, med, hi = (np.full(n, np.nan) for _ in range(3))
    for i, s in enumerate(steps):
        sc = np.array([c.score for c in s.candidates if c.reachable], np.float64)
        sc = sc[np.isfinite(sc)]
        if len(sc):
            lo[i], med[i], hi[i] = sc.min(), np.median(sc), sc.max()
    finite = np.concatenate([chosen[np.isfinite(chosen)], hi[np.isfinite(hi)], lo[np.isfinite(lo)]])
    in_unit = not len(finite) or (finite.min() >= -1e-9 and finite.max() <= 1.0 + 1e-9)
    scale = 1.0 if in_unit else float(np.abs(finite).max() or 1.0)
    stage = {k: np.array([1e3 * s.timings.get(k, np.nan) for s in steps], np.float64) for k in STAGES}
    q_min = loop_setting(ep.start, "q_min", 0.9)
    n_grasps = np.array([len(s.grasps) for s in steps], np.float64)
    n_good = np.array([int((s.grasps.qualities >= q_min).sum()) if len(s.grasps) else 0 for s in steps], np.float64)
    return EpisodeSeries(x, q, loop_setting(ep.start, "q_max", 0.95), q_min, chosen, scale, lo, med, hi, stage,
                         n_grasps, n_good, score_unit(ep.start.policy if ep.start is not None else None))


def value_range(*arrays: NDArray[np.float64], floor: float | None = None) -> tuple[float, float]:
    """A y range over the finite values of ``arrays`` with 8 % headroom (so the top tick and the
    marker are not clipped); (0, 1) when none is finite. ``floor`` fixes the lower end."""
    v = np.concatenate([np.asarray(a, np.float64).ravel() for a in arrays]) if arrays else np.zeros(0)
    v = v[np.isfinite(v)]
    if not len(v):
        return (0.0, 1.0)
    lo = float(v.min()) if floor is None else floor
    hi = float(v.max())
    span = hi - lo if hi > lo else max(abs(hi), 1.0)
    return (lo - (0.0 if floor is not None else 0.08 * span), hi + 0.08 * span)


def _marker(values: NDArray[np.float64], current: int) -> NDArray[np.float64]:
    out = np.full(len(values), np.nan)
    if 0 <= current < len(values):
        out[current] = values[current]
    return out


def _two(arrays: tuple[NDArray[np.float64], ...]) -> tuple[NDArray[np.float64], ...]:
    """uPlot draws a line only through two points: a one-step episode is drawn at x = 0 and 1."""
    if len(arrays[0]) != 1:
        return arrays
    return (np.array([0.0, 1.0]),) + tuple(np.repeat(a, 2) for a in arrays[1:])


class PlotPanel:
    """The four charts (see module docstring) and a line of text on the current step."""

    def __init__(self, gui: Any) -> None:
        import viser.uplot as up

        self._up = up
        dot = up.Series_Points(show=True, size=11.0, width=2.0, fill="#000000")
        x = np.array([0.0, 1.0])
        z = np.zeros(2)

        def axes(label: str) -> tuple[Any, ...]:
            # size 56: room for 4-digit ticks; the top tick is not clipped with a little headroom
            return (up.Axis(label="step", incrs=(1.0,)), up.Axis(label=label, size=56.0))

        self.quality = gui.add_uplot(
            data=(x, z, z, z, z), series=(
                up.Series(label="step"),
                up.Series(label="best quality", stroke="#1f77b4", width=2),
                up.Series(label="q_max", stroke="#999999", width=1, dash=(4.0, 4.0)),
                up.Series(label="chosen score", stroke="#d62728", width=2),
                up.Series(label="shown step", stroke="#000000", width=0, points=dot)),
            scales={"x": up.Scale(time=False), "y": up.Scale(auto=False, range=(0.0, 1.05))},
            axes=axes("quality · score"), title="quality over the episode", aspect=1.5, padding=(14, 8, 0, 0))
        self.candidates = gui.add_uplot(
            data=(x, z, z, z, z, z), series=(
                up.Series(label="step"),
                up.Series(label="highest", stroke="#2ca02c", width=1.5),
                up.Series(label="median", stroke="#7f7f7f", width=1.5, dash=(3.0, 3.0)),
                up.Series(label="lowest", stroke="#9467bd", width=1.5),
                up.Series(label="chosen", stroke="#d62728", width=2),
                up.Series(label="shown step", stroke="#000000", width=0, points=dot)),
            scales={"x": up.Scale(time=False)}, axes=axes("candidate score"),
            title="candidate scores (reachable views)", aspect=1.5, padding=(14, 8, 0, 0))
        colours = ("#8c564b", "#17becf", "#ff7f0e", "#1f77b4")
        self.stages = gui.add_uplot(
            data=(x,) + (z,) * (len(STAGES) + 1), series=(up.Series(label="step"),) + tuple(
                up.Series(label=k, stroke=c, width=2) for k, c in zip(STAGES, colours, strict=True))
            + (up.Series(label="shown step", stroke="#000000", width=0, points=dot),),
            scales={"x": up.Scale(time=False)}, axes=axes("ms"), title="time per stage (ms)", aspect=1.5,
            padding=(14, 8, 0, 0))
        self.grasps = gui.add_uplot(
            data=(x, z, z, z), series=(
                up.Series(label="step"),
                up.Series(label="grasps detected", stroke="#1f77b4", width=2),
                up.Series(label="quality >= q_min", stroke="#2ca02c", width=2),
                up.Series(label="shown step", stroke="#000000", width=0, points=dot)),
            scales={"x": up.Scale(time=False)}, axes=axes("grasps"), title="grasps per step", aspect=1.5,
            padding=(14, 8, 0, 0))
        self.text = gui.add_markdown("")
        self.series: EpisodeSeries | None = None
        self._ranges: dict[int, tuple[tuple[float, float], tuple[float, float]]] = {}
        self._n_steps = 2
        self.data: tuple[NDArray[np.float64], ...] = ()

    def _set_range(self, plot: Any, yr: tuple[float, float]) -> None:
        """Set ``plot``'s y range and the x range of the episode (a little room beyond the first and
        last step, so the shown-step marker is not cut at the edge)."""
        xr = (-0.15, max(self._n_steps - 1, 1) + 0.15)
        if self._ranges.get(id(plot)) != (xr, yr):  # only what changed goes to the browser
            self._ranges[id(plot)] = (xr, yr)
            plot.scales = {"x": self._up.Scale(time=False, auto=False, range=xr),
                           "y": self._up.Scale(auto=False, range=yr)}

    def show(self, ep: Any, current: int) -> None:
        """Fill the charts for ``ep`` and mark step ``current``."""
        if not ep.steps:
            return
        s = episode_series(ep)
        self.series = s
        current = min(max(int(current), 0), len(s.x) - 1)
        self._n_steps = len(s.x)
        self._set_range(self.quality, (0.0, 1.05))
        chosen = s.chosen / s.score_scale
        self.data = _two((s.x, s.best_quality, np.full_like(s.x, s.q_max), chosen, _marker(s.best_quality, current)))
        self.quality.data = self.data
        # NaN (a step without candidates) breaks uPlot's own auto range: the ranges are set here
        self._set_range(self.candidates, value_range(s.cand_min, s.cand_max, s.chosen))
        self.candidates.data = _two((s.x, s.cand_max, s.cand_median, s.cand_min, s.chosen, _marker(s.chosen, current)))
        first = s.stage_ms[STAGES[-1]]
        self._set_range(self.stages, value_range(*s.stage_ms.values(), floor=0.0))
        self.stages.data = _two((s.x,) + tuple(s.stage_ms[k] for k in STAGES) + (_marker(first, current),))
        self._set_range(self.grasps, value_range(s.n_grasps, s.n_good, floor=0.0))
        self.grasps.data = _two((s.x, s.n_grasps, s.n_good, _marker(s.n_grasps, current)))
        rec = ep.steps[current]
        scaled = (f" · chosen score ÷ {s.score_scale:.4g} on the quality chart ({s.unit})" if s.score_scale != 1.0
                  else f" · scores: {s.unit}")
        times = ", ".join(f"{k} {s.stage_ms[k][current]:.0f} ms" for k in STAGES if np.isfinite(s.stage_ms[k][current]))
        self.text.content = (f"step {rec.step}: best quality **{rec.best_quality:.3f}**, "
                             f"{int(s.n_grasps[current])} grasps ({int(s.n_good[current])} >= q_min {s.q_min:g})"
                             + (f", chosen score {rec.chosen_view.score:.4g}" if rec.chosen_view is not None else "")
                             + f"{scaled}  \n{times}")
