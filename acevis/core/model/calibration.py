"""Grasp-quality calibration: the quality head's output as a success probability.

The network's sigmoid output ranks grasps well but is not a probability of the grasp a policy
actually executes (the best of hundreds of candidates is optimistic by selection). A
:class:`QualityCalibration` maps the raw logit to a calibrated probability; it is fitted on
held-out scenes against physics trials of exactly those executed grasps (``acevis calibrate``),
stored in the checkpoint (``"calibration"``, plain JSON) and applied by
:meth:`acevis.core.model.network.ACENBVModel.predict_grasps`, so every consumer (detector,
planner, web app, :mod:`acevis.core.imagine`) sees calibrated qualities.

Methods: ``identity`` (sigmoid of the logit), ``platt`` (sigmoid(a * logit + b + c * tilt + c2 * tilt^2)),
``isotonic`` (a monotone piecewise-linear map of the raw quality, knots ``xs -> ys``).

The view term ``c * tilt + c2 * tilt^2`` (Platt only; ``c = c2 = 0`` without it, ``c2 = 0`` for
the linear term of maps fitted before 2026-12-22): ``tilt`` is the grasp view's angle from straight
down in radians (:func:`view_tilt`). The quadratic term matters once views reach 60 deg: the raw
head's quality already falls with the tilt, but not as fast as the success rate between 0 and
30 deg, so a linear term fitted on 0-60 deg views underrates top-down grasps by 5 points and
overrates 30 deg ones by 3 (round 1, 1,200 executed grasps; docs/results/round1-rings60/). The raw head is not equally reliable for every
approach: with the shipped weights, top-down grasps succeeded 90 % of the time at a calibrated
0.76 on average, tilted ones ~5 points above theirs, so one map for all views misranks a top-down
view against a tilted one. Within one view the term is a constant: the ranking of its grasps, and
so which grasp a detector returns, does not change.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any, Literal

import numpy as np
import torch
from numpy.typing import NDArray

Method = Literal["identity", "platt", "isotonic"]


@dataclass
class QualityCalibration:
    """A fitted map raw logit -> success probability (see module docstring)."""

    method: Method = "identity"
    a: float = 1.0
    b: float = 0.0
    c: float = 0.0
    """Platt: logit offset per radian of the grasp view's tilt from straight down (0: no view term)."""
    c2: float = 0.0
    """Platt: logit offset per squared radian of the tilt (0: a linear view term, or none)."""
    xs: list[float] = field(default_factory=list)
    ys: list[float] = field(default_factory=list)
    info: dict[str, Any] = field(default_factory=dict)
    """How it was fitted: data, counts, ECE before/after (for the model card)."""

    def __post_init__(self) -> None:
        if self.method not in ("identity", "platt", "isotonic"):
            raise ValueError(f"calibration: method must be identity, platt or isotonic, got {self.method!r}")
        if self.method == "isotonic" and (len(self.xs) < 2 or len(self.xs) != len(self.ys)):
            raise ValueError(f"calibration: isotonic needs >= 2 knots xs/ys of equal length, got {len(self.xs)}/{len(self.ys)}")

    @property
    def is_identity(self) -> bool:
        return self.method == "identity"

    @property
    def has_view_term(self) -> bool:
        return self.method == "platt" and (self.c != 0.0 or self.c2 != 0.0)

    def apply(self, logit: torch.Tensor, tilt: torch.Tensor | None = None) -> torch.Tensor:
        """Calibrated quality (same shape as ``logit``) in [0, 1]; ``tilt`` (broadcastable to
        ``logit``, radians, :func:`view_tilt`) is required when the map has a view term."""
        if self.method == "platt":
            z = self.a * logit + self.b
            if self.has_view_term:
                if tilt is None:
                    raise ValueError("calibration: this map has a view term (c or c2 != 0): pass the grasp views' tilt")
                z = z + self.c * tilt + self.c2 * tilt * tilt
            return torch.sigmoid(z)
        q = torch.sigmoid(logit)
        if self.method == "isotonic":
            xs = torch.as_tensor(self.xs, dtype=q.dtype, device=q.device)
            ys = torch.as_tensor(self.ys, dtype=q.dtype, device=q.device)
            qc = q.clamp(float(xs[0]), float(xs[-1]))
            i = torch.searchsorted(xs, qc.contiguous(), right=True).clamp(1, len(xs) - 1)
            x0, x1, y0, y1 = xs[i - 1], xs[i], ys[i - 1], ys[i]
            t = torch.where(x1 > x0, (qc - x0) / (x1 - x0).clamp(min=1e-12), torch.zeros_like(qc))
            return y0 + t * (y1 - y0)
        return q

    def apply_numpy(self, raw_quality: NDArray[np.floating], tilt: NDArray[np.floating] | float | None = None) -> NDArray[np.float64]:
        """Calibrated quality of raw (sigmoid) qualities (``tilt`` radians, as :meth:`apply`)."""
        q = np.clip(np.asarray(raw_quality, np.float64), 1e-7, 1 - 1e-7)
        t = None if tilt is None else torch.as_tensor(np.asarray(tilt, np.float64))
        return self.apply(torch.from_numpy(np.log(q / (1 - q))), t).numpy()

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @staticmethod
    def from_dict(d: dict[str, Any] | None) -> QualityCalibration:
        if not d:
            return QualityCalibration()
        try:
            return QualityCalibration(method=d.get("method", "identity"), a=float(d.get("a", 1.0)), b=float(d.get("b", 0.0)),
                                      c=float(d.get("c", 0.0)), c2=float(d.get("c2", 0.0)),
                                      xs=[float(x) for x in d.get("xs", [])], ys=[float(y) for y in d.get("ys", [])],
                                      info=dict(d.get("info", {})))
        except (TypeError, ValueError, AttributeError) as e:
            raise ValueError(f"calibration: cannot read {str(d)[:80]!r}: {e}") from e


def view_tilt(views: torch.Tensor) -> torch.Tensor:
    """Angle (radians) of approach directions ``views (..., 3)`` (world or task frame: both have
    +z up) from straight down: 0 for a top-down grasp, pi/2 for a horizontal one. Shape ``(...)``."""
    down = -views[..., 2] / views.norm(dim=-1).clamp(min=1e-12)
    return torch.arccos(down.clamp(-1.0, 1.0))


# ---------------------------------------------------------------------------------------------- fitting
def _logit(q: NDArray) -> NDArray[np.float64]:
    q = np.clip(np.asarray(q, np.float64), 1e-6, 1 - 1e-6)
    return np.log(q / (1 - q))


def fit_platt(raw_quality: NDArray, success: NDArray, tilt: NDArray | None = None, iters: int = 100,
              view_order: int = 1) -> QualityCalibration:
    """Platt scaling on the logit (and, given ``tilt`` radians per sample, the view term of
    ``view_order`` 1 (linear) or 2 (quadratic)): Newton's method with backtracking on the log loss."""
    if view_order not in (1, 2):
        raise ValueError(f"calibration: view_order must be 1 or 2, got {view_order!r}")
    x = _logit(raw_quality)
    y = np.asarray(success, np.float64)
    t = None if tilt is None else np.asarray(tilt, np.float64)
    cols = [x, np.ones_like(x)] + ([] if t is None else [t, t * t][:view_order])
    X = np.stack(cols, 1)

    def loss(w: NDArray) -> float:
        z = X @ w
        return float(np.mean(np.logaddexp(0.0, z) - y * z))

    w = np.zeros(X.shape[1])
    w[0] = 1.0
    cur = loss(w)
    for _ in range(iters):
        p = 0.5 * (1 + np.tanh(0.5 * (X @ w)))
        g = X.T @ (p - y) / len(y)
        H = (X * (p * (1 - p))[:, None]).T @ X / len(y) + 1e-9 * np.eye(X.shape[1])
        step = np.linalg.solve(H, g)
        step_size = 1.0
        while step_size > 1e-6:
            new = loss(w - step_size * step)
            if new <= cur:
                break
            step_size *= 0.5
        w, done = w - step_size * step, cur - new < 1e-12
        cur = min(cur, new)
        if done:
            break
    return QualityCalibration("platt", a=float(w[0]), b=float(w[1]), c=float(w[2]) if len(w) > 2 else 0.0,
                              c2=float(w[3]) if len(w) > 3 else 0.0)


def fit_isotonic(raw_quality: NDArray, success: NDArray, min_per_knot: int = 20) -> QualityCalibration:
    """Isotonic regression (pool adjacent violators) on the raw quality with blocks of at least
    ``min_per_knot`` samples, as a piecewise-linear map through the blocks' (mean q, rate)."""
    order = np.argsort(raw_quality, kind="stable")
    x = np.asarray(raw_quality, np.float64)[order]
    y = np.asarray(success, np.float64)[order]
    blocks: list[list[float]] = []  # [sum_x, sum_y, n]

    def mean(b: list[float]) -> float:
        return b[1] / b[2]

    def push(b: list[float]) -> None:
        blocks.append(b)
        while len(blocks) > 1 and (mean(blocks[-2]) >= mean(blocks[-1]) or blocks[-2][2] < min_per_knot):
            sx, sy, n = blocks.pop()
            blocks[-1] = [blocks[-1][0] + sx, blocks[-1][1] + sy, blocks[-1][2] + n]

    for xi, yi in zip(x, y, strict=True):
        push([xi, yi, 1.0])
    while len(blocks) > 1 and blocks[-1][2] < min_per_knot:  # a short last block joins its neighbour
        sx, sy, n = blocks.pop()
        blocks[-1] = [blocks[-1][0] + sx, blocks[-1][1] + sy, blocks[-1][2] + n]
    xs = [b[0] / b[2] for b in blocks]
    ys = [mean(b) for b in blocks]
    xs, ys = [0.0] + xs + [1.0], [ys[0]] + ys + [ys[-1]]
    return QualityCalibration("isotonic", xs=[float(v) for v in xs], ys=[float(v) for v in ys])
