"""A minimal policy to copy when adding your own (not registered).

1. Copy this file to ``my_policy.py`` next to it, rename the classes and the registry name.
2. Add the module to ``_BUILTIN_MODULES`` in ``acevis/core/policies/__init__.py`` (or import it
   before calling ``make_policy``), then ``acevis run --policy my-policy``.

The loop calls ``reset`` once per episode, ``first_view`` once, then per step ``detect`` and (if
it did not stop) ``plan``. ``plan`` returns every candidate it scored (they are all logged) and the
index of the chosen one, or ``None`` with a :class:`StopReason`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from acevis.core.loop import Plan, StepContext
from acevis.core.policies.base import (
    CandidateViewConfig,
    DetectorChoice,
    PolicyBase,
    argmax_reachable,
    candidate_poses,
    make_detector,
    scored_candidates,
)
from acevis.core.records import StopReason


@dataclass
class RandomViewConfig(DetectorChoice, CandidateViewConfig):
    """Go to a random reachable candidate view (a sanity baseline)."""


class RandomView(PolicyBase):
    name = "random-view"

    def __init__(self, cfg: RandomViewConfig) -> None:
        super().__init__(make_detector(cfg))
        self.cfg = cfg

    def plan(self, ctx: StepContext) -> Plan:
        poses, reachable = candidate_poses(ctx, self.cfg)
        scores = np.random.default_rng(ctx.step).random(len(poses))
        chosen = argmax_reachable(scores, reachable)
        reason = StopReason.CONTINUE if chosen is not None else StopReason.NO_CANDIDATES
        return Plan(scored_candidates(poses, reachable, scores), chosen, reason)


# To register: @register_policy("random-view", RandomViewConfig, "a random reachable candidate")
def make_random_view(cfg: RandomViewConfig) -> RandomView:
    return RandomView(cfg)
