"""The training loss (Sec. 4.4) and the validation metrics."""

from __future__ import annotations

import numpy as np
import torch

from acevis.core.grasp import flip_half_turn, rotation_from_view_angle, view_angle_from_rotation
from acevis.train.losses import grasp_losses, rotation_loss
from acevis.train.metrics import classification_metrics, roc_auc


def test_rotation_loss_invariant_to_half_turn():
    g = torch.Generator().manual_seed(0)
    a = torch.rand(100, generator=g) * 6 - 3
    pred = torch.nn.functional.normalize(torch.randn(100, 2, generator=g), dim=-1)
    torch.testing.assert_close(rotation_loss(pred, a), rotation_loss(pred, a + np.pi), atol=1e-5, rtol=0)
    # zero at the right angle (either of the two equivalent ones), maximal a quarter turn away
    exact = torch.stack([torch.cos(2 * a), torch.sin(2 * a)], -1)
    assert float(rotation_loss(exact, a).abs().max()) < 1e-5
    assert float(rotation_loss(exact, a + np.pi).abs().max()) < 1e-5
    torch.testing.assert_close(rotation_loss(exact, a + np.pi / 2), torch.full_like(a, 2.0), atol=1e-5, rtol=0)


def test_half_turned_grasp_gives_the_same_rotation_target():
    """The equivalent grasp (turned by pi about the approach) has an angle differing by pi: the same target."""
    rng = np.random.default_rng(1)
    v = rng.normal(size=(50, 3))
    v[:, 2] = -np.abs(v[:, 2]) - 0.5
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    R = rotation_from_view_angle(v, rng.uniform(-np.pi, np.pi, 50))
    _, a1 = view_angle_from_rotation(R)
    _, a2 = view_angle_from_rotation(flip_half_turn(R))
    pred = torch.nn.functional.normalize(torch.randn(50, 2), dim=-1)
    torch.testing.assert_close(rotation_loss(pred, torch.as_tensor(a1)), rotation_loss(pred, torch.as_tensor(a2)),
                               atol=1e-6, rtol=0)


def test_rotation_and_width_only_on_positives():
    pred = {"q_logit": torch.zeros(1, 4), "rot": torch.tensor([[[1.0, 0.0]] * 4]), "width": torch.full((1, 4), 0.04)}
    lab = torch.tensor([[1.0, 0.0, 1.0, 0.0]])
    mask = torch.ones(1, 4, dtype=torch.bool)
    a = torch.zeros(1, 4)
    w = torch.full((1, 4), 0.04)
    base = grasp_losses(pred, lab, a, w, mask)
    a2, w2 = a.clone(), w.clone()
    a2[0, 1], w2[0, 3] = 1.0, 0.0  # change targets of negatives only
    same = grasp_losses(pred, lab, a2, w2, mask)
    for k in ("rotation", "width"):
        assert float(same[k]) == float(base[k]) == 0.0
    a2[0, 0] = np.pi / 2  # a positive: now it counts (mean over the 2 positives: 2 / 2)
    assert abs(float(grasp_losses(pred, lab, a2, w, mask)["rotation"]) - 1.0) < 1e-6
    assert abs(float(base["quality"]) - np.log(2)) < 1e-6


def test_auc_matches_pairwise_definition():
    rng = np.random.default_rng(0)
    s = np.round(rng.random(300), 2)  # ties on purpose
    y = rng.random(300) < 0.3
    pos, neg = s[y], s[~y]
    brute = ((pos[:, None] > neg[None]).sum() + 0.5 * (pos[:, None] == neg[None]).sum()) / (len(pos) * len(neg))
    assert abs(roc_auc(s, y) - brute) < 1e-12
    m = classification_metrics(np.array([0.95, 0.92, 0.2, 0.6]), np.array([1, 0, 0, 1]))
    assert m["precision_at_0.9"] == 0.5 and m["n_at_0.9"] == 2 and m["accuracy"] == 0.75 and m["auc"] == 0.75


def test_top1_success_takes_the_label_of_each_groups_best_grasp():
    from acevis.train.metrics import top1_success

    q = np.array([0.2, 0.9, 0.5, 0.7, 0.7, 0.1, 0.3])
    y = np.array([1, 0, 1, 1, 0, 0, 0])
    g = np.array([5, 5, 5, 2, 2, 9, 9])  # groups need not be sorted or contiguous ids
    m = top1_success(q, y, g)
    # group 5: best q 0.9 -> label 0; group 2: tie 0.7/0.7 -> the first (label 1); group 9: best 0.3 -> 0
    assert m["top1"] == 1 / 3 and m["top1_groups"] == 3
    assert m["top1_oracle"] == 2 / 3  # groups 5 and 2 have a positive
    assert abs(m["top1_mean_q"] - (0.9 + 0.7 + 0.3) / 3) < 1e-12
    perm = np.random.default_rng(0).permutation(len(q))
    assert top1_success(q[perm], y[perm], g[perm])["top1_oracle"] == m["top1_oracle"]
    assert np.isnan(top1_success(q[:0], y[:0], g[:0])["top1"])
