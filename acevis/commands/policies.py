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
