"""List the NBV policies and their parameters (each parameter is also an `acevis run` option).

examples:
  acevis policies              all policies, one line each
  acevis policies breyer-ig    the parameters of one policy with their defaults
"""

from __future__ import annotations

import argparse
import dataclasses
import sys


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("name", nargs="?", default=None, help="a policy to describe in full")


def main(args: argparse.Namespace) -> int:
    from acevis.config import field_docs
    from acevis.core.policies import UnknownPolicyError, get_spec, policy_specs

    if args.name is None:
        specs = policy_specs()
        width = max(len(n) for n in specs)
        for name, spec in specs.items():
            print(f"{name:<{width}}  {spec.summary}")
        print()
        print(detector_table())
        print("\nacevis policies NAME   shows a policy's parameters")
        return 0
    try:
        spec = get_spec(args.name)
    except UnknownPolicyError as e:
        print(f"acevis policies: {e}", file=sys.stderr)
        return 2
    print(f"{spec.name}: {spec.summary}\n")
    docs = field_docs(spec.config_cls)
    cfg = spec.config_cls()
    for f in dataclasses.fields(cfg):
        opt = "--" + f.name.replace("_", "-")
        print(f"  {opt:<24} {getattr(cfg, f.name)!s:<14} {docs.get(f.name, '')}")
    return 0


DETECTOR_WHY = {
    "geometric": "model-free antipodal grasps on the fused TSDF, any approach",
    "model": "the ACE-NBV network: grasps approach along the current camera's axis",
    "checked": "the ACE-NBV network's grasps that also pass the geometric detector's tests on the fused TSDF "
               "(contacts on the target, fingers clear, antipodal), re-centred, with the network's quality",
    "6dof": "the learned GIGA-style network: quality, rotation and width at any point, any approach (the "
            "baselines' own detector, as in the papers they come from)",
}


def detector_table() -> str:
    """Which grasp detector each policy uses by default and under each preset, and what each is."""
    from acevis.core.policies import policy_specs
    from acevis.presets import PRESETS, policy_values

    names = list(PRESETS)
    rows = [["policy", "default", *[f"--preset {n}" for n in names]]]
    for name, spec in policy_specs().items():
        default = str(getattr(spec.config_cls(), "detector", "-"))
        rows.append([name, default, *[str(policy_values(PRESETS[n], spec.config_cls, batch=True, name=name).get(
            "detector", default)) for n in names]])
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["grasp detector per policy:"] + ["  " + "  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip()
                                               for r in rows]
    lines += [f"  {k}: {v}" for k, v in DETECTOR_WHY.items()]
    return "\n".join(lines)
