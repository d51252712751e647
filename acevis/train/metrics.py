"""Validation metrics: grasp-quality classification and depth error."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray


def roc_auc(scores: NDArray[np.floating], labels: NDArray[np.integer]) -> float:
    """Area under the ROC curve (Mann-Whitney U with average ranks for ties); NaN if one class is absent."""
    s = np.asarray(scores, np.float64)
    y = np.asarray(labels).astype(bool)
    n_pos, n_neg = int(y.sum()), int((~y).sum())
    if n_pos == 0 or n_neg == 0:
        return float("nan")
    order = np.argsort(s, kind="mergesort")
    ranks = np.empty(len(s))
    sorted_s = s[order]
    i = 0
    while i < len(s):  # average ranks of ties
        j = i
        while j + 1 < len(s) and sorted_s[j + 1] == sorted_s[i]:
            j += 1
        ranks[order[i : j + 1]] = 0.5 * (i + j) + 1.0
        i = j + 1
    return float((ranks[y].sum() - n_pos * (n_pos + 1) / 2) / (n_pos * n_neg))


def classification_metrics(q: NDArray[np.floating], labels: NDArray[np.integer], threshold: float = 0.5,
                           high: float = 0.9) -> dict[str, float]:
    """accuracy / precision / recall at ``threshold``, AUC, precision and coverage at q > ``high``."""
    q = np.asarray(q, np.float64)
    y = np.asarray(labels).astype(bool)
    pred = q > threshold
    tp = int((pred & y).sum())
    hi = q > high
    return {
        "n": int(len(q)), "positive_rate": float(y.mean()) if len(y) else float("nan"),
        "accuracy": float((pred == y).mean()) if len(y) else float("nan"),
        "precision": tp / max(int(pred.sum()), 1) if pred.any() else float("nan"),
        "recall": tp / max(int(y.sum()), 1) if y.any() else float("nan"),
        "auc": roc_auc(q, y),
        "precision_at_0.9": float((hi & y).sum() / hi.sum()) if hi.any() else float("nan"),
        "n_at_0.9": int(hi.sum()),
    }


def top1_success(q: NDArray[np.floating], labels: NDArray[np.integer], group: NDArray[np.integer]) -> dict[str, float]:
    """What a detector that executes its highest-quality grasp would get: per ``group`` (a sample:
    one observation and grasp view with its labelled centres), the label of the grasp with the
    highest ``q``; ``top1`` is their mean, ``top1_oracle`` the share of groups with any positive
    (the ceiling), ``top1_mean_q`` the mean top quality (compare with ``top1`` for calibration).
    NaN for no groups. Ties go to the first grasp in the input order."""
    q = np.asarray(q, np.float64)
    y = np.asarray(labels).astype(bool)
    g = np.asarray(group)
    if len(q) == 0:
        return {"top1": float("nan"), "top1_oracle": float("nan"), "top1_mean_q": float("nan"), "top1_groups": 0}
    order = np.lexsort((np.arange(len(q)), -q, g))  # by group, then q descending, then input order
    g_sorted = g[order]
    first = np.r_[True, g_sorted[1:] != g_sorted[:-1]]
    top = order[first]
    any_pos = np.logical_or.reduceat(y[order], np.flatnonzero(first))
    return {"top1": float(y[top].mean()), "top1_oracle": float(any_pos.mean()), "top1_mean_q": float(q[top].mean()),
            "top1_groups": int(len(top))}
