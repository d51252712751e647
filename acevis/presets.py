"""Named settings of the loop and the policies: ``--preset NAME`` on ``acevis run`` and ``acevis eval``.

A preset fills in loop options and policy parameters that the command line leaves unset; every
option given explicitly (``--q-min 0.5``, ``--policy-arg detector=geometric``, ``--detector``)
wins over it. What a preset set is written out like any other option (``config.json``, the
``command`` of an evaluation), so a run made with one is reproduced without it.

``table1`` is the setting of our Table 1 (docs/results/table1.md): the paper's experiment with
the calibrated shipped checkpoints, measured best on this platform (issue 10). ``table2`` is the
same loop on the five hard scene families (docs/results/table2.md, :mod:`acevis.sim.hard_scenes`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any


@dataclass(frozen=True)
class Preset:
    """A named setting: loop values and policy parameters (each applied where the policy has it)."""

    name: str
    summary: str
    loop: dict[str, Any] = field(default_factory=dict)
    """LoopConfig fields."""
    policy: dict[str, Any] = field(default_factory=dict)
    """Policy config fields, applied to every policy whose config has the field."""
    candidate_views: dict[str, Any] = field(default_factory=dict)
    """Fields of the NBV candidate set (:class:`CandidateViewConfig`): only policies that plan over
    it get them (fixed-traj keeps its own circle)."""
    sim: dict[str, Any] = field(default_factory=dict)
    """SimConfig fields (``--sim-...``) for runs on the SAPIEN scene."""
    per_policy: dict[str, dict[str, Any]] = field(default_factory=dict)
    """Policy config fields for one policy by name, applied after ``policy`` and ``candidate_views``
    (e.g. each baseline's own detector)."""
    batch_only: dict[str, Any] = field(default_factory=dict)
    """Policy fields applied by ``acevis eval`` only (speed settings that change no choice)."""
    policies: tuple[str, ...] = ()
    """What ``acevis eval --preset NAME`` evaluates when ``--policies`` is not given (table order)."""


TABLE1_POLAR_DEG: tuple[float, ...] = (0.0, 15.0, 30.0, 45.0, 60.0)
"""Candidate rings of ``--preset table1`` (degrees from straight down; 0 = the top-down view, down to
the reference code's 60 deg); ``acevis calibrate`` draws its views from the same rings."""

TABLE1_POLICIES: tuple[str, ...] = ("initial-view", "top-view", "fixed-traj", "breyer-ig", "ace-nbv-no-geo-ray",
                                     "ace-nbv-no-nvs", "ace-nbv", "giga-nbv")
"""The rows of our Table 1, in the paper's order (giga-nbv last: the paper ran it on the real robot only)."""

PRESETS: dict[str, Preset] = {
    "table1": Preset(
        name="table1",
        summary="our Table 1: learned detector for every policy, calibrated qualities, stop at q 0.9 or when no "
                "candidate is imagined better than the current grasp, then execute the best grasp (q_min 0); "
                "candidate rings 0/15/30/45/60 deg (the top-down view among them, down to the reference code's 60 deg)",
        loop={"q_max": 0.9, "q_min": 0.0},
        policy={"detector": "model", "stop_on_no_gain": True},
        candidate_views={"polar_deg": TABLE1_POLAR_DEG},
        batch_only={"imagine_depth": False},
        policies=TABLE1_POLICIES,
    ),
    "table2": Preset(
        name="table2",
        summary="our Table 2 in simulation: the five hard scene families (--sim-scenes hard: seed s is family "
                "s % 5, so --episodes 300 is 60 instances of each), a 5 cm lift (their boards leave 6.5-8 cm), every "
                "policy grasping with the model-free 6-DoF detector (detector=geometric: the learned one never saw a "
                "fixture) and executing only grasps the arm can reach (reachable_only); table1's stop rule",
        loop={"q_max": 0.9, "q_min": 0.0, "reachable_only": True},
        policy={"detector": "geometric", "stop_on_no_gain": True},
        candidate_views={"polar_deg": TABLE1_POLAR_DEG},
        sim={"scenes": "hard", "lift_height": 0.05},
        batch_only={"imagine_depth": False},
        policies=TABLE1_POLICIES,
    ),
    "table1-paper": Preset(
        name="table1-paper",
        summary="Table 1 as the paper ran it: every baseline grasps with its own learned 6-DoF detector "
                "(detector=6dof: the GIGA-style network on the fused TSDF, VGN's selection, any approach), breyer-ig "
                "on active_grasp's views (15/30 deg x 8) with its constant travel cost, ACE-NBV and its ablations with "
                "the ACE network and table1's stop rule; the 6-DoF qualities raw (the balanced-training sigmoid VGN's "
                "0.9 threshold reads), ACE's calibrated; only grasps the arm can reach (active_grasp's IK filter); "
                "q_min 0 so that one run answers every abort threshold (the page re-reads it at the paper's 0.9)",
        loop={"q_max": 0.9, "q_min": 0.0, "reachable_only": True},
        policy={"detector": "model", "stop_on_no_gain": True},
        candidate_views={"polar_deg": TABLE1_POLAR_DEG},
        per_policy={
            **{p: {"detector": "6dof", "detector_quality": "raw"} for p in ("initial-view", "top-view", "fixed-traj",
                                                                             "giga-nbv")},
            "breyer-ig": {"detector": "6dof", "detector_quality": "raw", "polar_deg": (15.0, 30.0), "cost_weight": 0.0},
        },
        batch_only={"imagine_depth": False, "render_depth": False},
        policies=TABLE1_POLICIES,
    ),
}


def preset_names() -> list[str]:
    return list(PRESETS)


def get_preset(name: str) -> Preset:
    try:
        return PRESETS[name]
    except KeyError:
        raise ValueError(f"unknown preset {name!r}: choose one of {', '.join(PRESETS)}") from None


def describe_presets() -> str:
    """One line per preset, for ``--help``."""
    return "; ".join(f"{p.name}: {p.summary}" for p in PRESETS.values())


def add_preset_argument(parser: Any) -> None:
    """The ``--preset NAME`` option (``acevis run`` and ``acevis eval``)."""
    parser.add_argument("--preset", choices=preset_names(), default=None,
                        help="fill in the loop options and policy parameters of a named setting; what the command "
                             "line sets itself wins (" + describe_presets().replace("%", "%%") + ")")


def policy_values(preset: Preset, config_cls: type, batch: bool = False, name: str | None = None) -> dict[str, Any]:
    """The preset's values for one policy's config class (only the fields it has); ``name``: the
    policy's registered name, for the preset's per-policy values."""
    from acevis.core.policies.base import CandidateViewConfig

    names = {f.name for f in dataclasses.fields(config_cls)}
    wanted = dict(preset.policy)
    if issubclass(config_cls, CandidateViewConfig):
        wanted.update(preset.candidate_views)
    if name is not None:
        wanted.update(preset.per_policy.get(name, {}))
    if batch:
        wanted.update(preset.batch_only)
    return {k: v for k, v in wanted.items() if k in names}


def policy_arg_strings(preset: Preset, names: Sequence[str], batch: bool = True) -> list[str]:
    """``POLICY.KEY=VALUE`` strings (the form of ``--policy-arg``) for the listed policies; put them
    before the user's own so that those win."""
    from acevis.core.policies import get_spec

    out: list[str] = []
    for n in names:
        for k, v in policy_values(preset, get_spec(n).config_cls, batch, name=n).items():
            out.append(f"{n}.{k}={_text(v)}")
    return out


def apply_loop(preset: Preset, args: Any, explicit: Iterable[str]) -> None:
    """Set the preset's loop values, and its SimConfig values on the ``--sim-...`` options that
    ``args`` has, where the command line did not."""
    given = set(explicit)
    for k, v in preset.loop.items():
        if k not in given:
            setattr(args, k, v)
    for k, v in preset.sim.items():
        dest = "sim_" + k
        if dest not in given and hasattr(args, dest):
            setattr(args, dest, v)


def _text(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, tuple | list):
        return ",".join(_text(x) for x in v)
    return str(v)


def threshold_hint(q_min: float, detectors: Iterable[str], preset: str | None) -> str | None:
    """A note for a run on the learned detector with the paper's q_min and no preset: the shipped
    qualities are calibrated success probabilities, which rarely reach 0.9, so such a run looks for
    all its views and aborts often. None when it does not apply."""
    if preset or q_min < 0.9 or "model" not in set(detectors):
        return None
    return (f"note: q_min {q_min:g} with the learned detector: its qualities are calibrated success probabilities "
            "and rarely reach it, so episodes use every view and often abort; --preset table1 is the loop measured "
            "on them (docs/results/table1.md)")
