"""Reliability of predicted success probabilities against outcomes, in numpy alone (no torch):
the expected calibration error (ECE) with its reliability table, a scene-bootstrap interval for
it, the ECE a perfectly calibrated predictor shows by chance (its noise floor) and the log loss.

Used by ``acevis calibrate`` (:mod:`acevis.train.calibrate`) on the grasps it tries, and by the
evaluation report (:mod:`acevis.eval.loop_calibration`) on the grasps the loop executed.
Qualities ``q`` are ``(N,)`` floats in [0, 1], outcomes ``success`` ``(N,)`` 0/1.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray


def expected_calibration_error(q: NDArray, success: NDArray, bins: int = 10) -> tuple[float, list[dict[str, float]]]:
    """ECE with ``bins`` equal-width bins over [0, 1] (sum over bins of share x |mean q - success
    rate|), and the reliability table (per non-empty bin: lo, hi, n, mean_q, success)."""
    q = np.asarray(q, np.float64)
    y = np.asarray(success, np.float64)
    edges = np.linspace(0, 1, bins + 1)
    idx = _bin_index(q, bins)
    ece, table = 0.0, []
    for b in range(bins):
        m = idx == b
        if not m.any():
            continue
        mq, sr = float(q[m].mean()), float(y[m].mean())
        ece += m.mean() * abs(mq - sr)
        table.append({"lo": float(edges[b]), "hi": float(edges[b + 1]), "n": int(m.sum()), "mean_q": mq, "success": sr})
    return float(ece), table


def _bin_index(q: NDArray, bins: int) -> NDArray:
    """``(N,)`` bin of each quality: ``bins`` equal-width bins over [0, 1], 1.0 in the last."""
    inner_edges = np.linspace(0, 1, bins + 1)[1:-1]
    return np.clip(np.digitize(np.asarray(q, np.float64), inner_edges), 0, bins - 1)


def _bin_onehot(q: NDArray, bins: int) -> NDArray:
    """``(N, bins)`` membership of each quality in :func:`expected_calibration_error`'s bins."""
    return np.eye(bins)[_bin_index(q, bins)]


def ece_weighted(q: NDArray, success: NDArray, weights: NDArray, bins: int = 10) -> NDArray:
    """ECE for each row of sample ``weights`` ``(B, N)`` (a bootstrap's multiplicities): per bin
    ``|sum w (q - y)|``, summed, over ``sum w``; row ``w = 1`` gives :func:`expected_calibration_error`."""
    d = np.asarray(q, np.float64) - np.asarray(success, np.float64)
    w = np.atleast_2d(np.asarray(weights, np.float64))
    return np.abs((w * d) @ _bin_onehot(q, bins)).sum(1) / w.sum(1)


def ece_interval(q: NDArray, success: NDArray, groups: NDArray, bins: int = 10, n_boot: int = 2000,
                 seed: int = 0) -> tuple[float, float]:
    """95 % percentile interval of the ECE under a bootstrap over ``groups`` (scenes: the grasps of
    one scene are not independent), resampled with replacement."""
    g = np.unique(np.asarray(groups), return_inverse=True)[1]
    rng = np.random.default_rng(seed)
    picks = rng.integers(0, g.max() + 1, size=(n_boot, g.max() + 1))
    mult = np.stack([np.bincount(p, minlength=g.max() + 1) for p in picks])[:, g]  # (B, N)
    e = ece_weighted(q, success, mult, bins)
    return float(np.percentile(e, 2.5)), float(np.percentile(e, 97.5))


def ece_noise_floor(q: NDArray, bins: int = 10, n_sim: int = 2000, seed: int = 0) -> tuple[float, float]:
    """ECE that a *perfectly* calibrated predictor shows on these qualities by chance alone (each
    outcome drawn as Bernoulli(q)): the mean and the 95th percentile over ``n_sim`` draws. An ECE
    near this floor cannot be told apart from perfect calibration with this many samples."""
    q = np.asarray(q, np.float64)
    rng = np.random.default_rng(seed)
    y = rng.random((n_sim, len(q))) < q
    e = np.abs((q - y) @ _bin_onehot(q, bins)).sum(1) / len(q)
    return float(e.mean()), float(np.percentile(e, 95))


def log_loss(q: NDArray, success: NDArray) -> float:
    q = np.clip(np.asarray(q, np.float64), 1e-6, 1 - 1e-6)
    y = np.asarray(success, np.float64)
    return float(-(y * np.log(q) + (1 - y) * np.log(1 - q)).mean())
