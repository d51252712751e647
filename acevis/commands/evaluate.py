"""Batch-evaluate NBV policies on the same seeded SAPIEN scenes and tabulate the paper's metrics.

Episode i of every policy uses seed SEED_BASE + i. Episodes run in worker processes (one SAPIEN
scene each, kept for many episodes) or on a Ray cluster (--ray). Each finished episode is
appended at once to OUT/episodes.csv; rerunning the same command after a kill runs only the
missing episodes (and refuses if OUT came from different options). At the end OUT/table.md
(Table 1, k-views SR, why episodes failed, paired tests, calibration of the executed grasps),
OUT/table.csv and plots (rates.png, views.png, k_views.png, calibration.png) are written; the resolved
configuration is in OUT/config.json. Policy parameters: `acevis policies`, set with
--policy-arg [POLICY.]KEY=VALUE. Metric definitions: acevis/eval/metrics.py.

examples:
  acevis eval --policies initial-view,top-view,breyer-ig --episodes 100 --out out/eval
  acevis eval --policies ace-nbv --episodes 400 --out out/t1 --workers 2 --log failures
  acevis eval --policies breyer-ig --episodes 50 --out out/ray --ray auto
  acevis eval --policies top-view,breyer-ig --policy-arg detector=model --episodes 20 --out out/m
  acevis eval --preset table1 --policies top-view,ace-nbv --episodes 400 --out out/t1   (our Table 1 setting)
  acevis eval --preset table1 --episodes 400 --out out/t1        (all 8 rows of our Table 1)
  acevis eval --table-only out/eval
"""

from __future__ import annotations

import argparse
import os
import sys
from typing import Any

from acevis.config import non_negative_int as _non_negative_int
from acevis.config import positive_int as _positive_int


def add_arguments(p: argparse.ArgumentParser) -> None:
    from acevis.config import add_config_arguments
    from acevis.core.loop import LoopConfig
    from acevis.eval.runner import EVAL_SOURCE_KINDS
    from acevis.eval.spec import DEFAULT_SEED_BASE
    from acevis.sources import describe_sources

    p.add_argument("--policies", default=None, metavar="A,B,...",
                   help="comma-separated policy names (see `acevis policies`); with --preset table1 and no "
                        "--policies: the 8 rows of Table 1")
    p.add_argument("--episodes", type=_positive_int, default=100, metavar="N",
                   help="episodes (seeded scenes) per policy (default 100; the paper used 400)")
    p.add_argument("--out", default="out/eval", metavar="DIR", help="output folder (default out/eval)")
    p.add_argument("--workers", type=_non_negative_int, default=min(2, os.cpu_count() or 1), metavar="W",
                   help="worker processes (default min(2, cores)); 0 runs in this process; with --ray: actors")
    p.add_argument("--ray", default=None, metavar="ADDRESS",
                   help="run on a Ray cluster: 'auto', 'host:port', 'ray://host:port', or 'local' to start one")
    p.add_argument("--torch-threads", type=_positive_int, default=1, metavar="N",
                   help="torch threads per worker process (default 1)")
    p.add_argument("--seed-base", type=_non_negative_int, default=DEFAULT_SEED_BASE, metavar="S",
                   help=f"seed of episode 0 (default {DEFAULT_SEED_BASE}, clear of training scenes)")
    p.add_argument("--log", choices=("none", "failures", "all"), default="none",
                   help="record episodes under OUT/episodes/<policy>-seed<k>/ (default none). Each episode is "
                        "buffered in memory and written when it ends: all of them, or (failures) only "
                        "those that did not succeed")
    p.add_argument("--log-format", choices=("mcap", "both", "rrd"), default="mcap",
                   help="recorded episodes as .mcap (default: ~5 %% more CPU per episode; `acevis view` and "
                        "Rerun open it), both .mcap and .rrd (~40 %% more on cheap episodes), or .rrd")
    p.add_argument("--policy-arg", action="append", default=[], metavar="[POLICY.]KEY=VALUE",
                   help="set a policy parameter, for one policy (ace-nbv.q_max=0.9) or every listed policy "
                        "that has it (detector=model); repeatable")
    from acevis.presets import add_preset_argument

    add_preset_argument(p)
    p.add_argument("--max-new", type=_non_negative_int, default=None, metavar="N",
                   help="run at most N of the missing episodes, then stop (the rest on a later rerun)")
    p.add_argument("--retry-errors", action="store_true",
                   help="rerun episodes recorded with outcome 'error' (they count as done otherwise)")
    p.add_argument("--source", default="sim", metavar="SPEC",
                   help="where episodes run (default sim): " + describe_sources(EVAL_SOURCE_KINDS).replace("%", "%%")
                        + "; e.g. mypkg.scenes:make_source, importable in the workers")
    p.add_argument("--table-only", default=None, metavar="DIR",
                   help="only recompute DIR/table.md, table.csv and plots from DIR/episodes.csv")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--quiet", action="store_true", help="print only the table")
    add_config_arguments(p, LoopConfig, title="closed loop")
    try:
        from acevis.sim.config import SimConfig

        add_config_arguments(p, SimConfig, prefix="sim-", title="simulation")
    except ModuleNotFoundError:
        pass


def _err(msg: str) -> int:
    print(f"acevis eval: {msg}", file=sys.stderr)
    return 2


def command_line(args: argparse.Namespace) -> list[str]:
    """The ``acevis eval`` command that reproduces ``args`` (every option that is not at its default)."""
    parser = argparse.ArgumentParser(add_help=False)
    add_arguments(parser)
    out = ["acevis", "eval"]
    skip = {"table_only", "no_progress", "quiet", "max_new", "retry_errors"}
    for action in parser._actions:  # noqa: SLF001 - argparse has no public listing of actions
        if not action.option_strings or action.dest in skip or not hasattr(args, action.dest):
            continue
        value = getattr(args, action.dest)
        if value == action.default and action.dest not in ("policies", "episodes", "out"):
            continue
        if isinstance(action, argparse.BooleanOptionalAction):  # option_strings: --flag, --no-flag
            yes = next(o for o in action.option_strings if o.startswith("--") and not o.startswith("--no-"))
            out.append(yes if value else "--no-" + yes[2:])
            continue
        opt = max(action.option_strings, key=len)
        if action.nargs == 0:
            if value:
                out.append(opt)
        elif isinstance(value, list):
            for v in value:
                out += [opt, str(v)]
        elif isinstance(value, tuple):
            out += [opt, ",".join(map(str, value))]
        elif value is not None:
            out += [opt, str(value)]
    return out


def apply_preset(args: argparse.Namespace, names: list[str]) -> None:
    """Expand ``--preset`` into ``args``: its loop values where the command line set none, its policy
    parameters as ``--policy-arg`` entries before the user's own (so those win)."""
    from acevis.presets import apply_loop, get_preset, policy_arg_strings

    preset = get_preset(args.preset)
    apply_loop(preset, args, getattr(args, "explicit_options", ()))
    args.policy_arg = policy_arg_strings(preset, names, batch=True) + list(args.policy_arg)
    args.preset = None  # expanded: the recorded command carries the values themselves


def main(args: argparse.Namespace) -> int:
    from acevis.eval.report import markdown_table, write_report

    if args.table_only:
        try:
            rep = write_report(args.table_only)
        except FileNotFoundError as e:
            return _err(str(e))
        print(markdown_table(rep.summaries), end="")
        if not args.quiet:
            print(f"{rep.n_rows} episodes -> {rep.table_md}, {rep.table_csv}, " + ", ".join(map(str, rep.plots)))
        return 0
    if not args.policies and args.preset:
        from acevis.presets import get_preset

        args.policies = ",".join(get_preset(args.preset).policies)
    if not args.policies:
        return _err("--policies is required (e.g. --policies top-view,breyer-ig), or use --table-only DIR")

    from acevis.config import config_from_args, config_to_dict
    from acevis.core.loop import LoopConfig
    from acevis.core.policies import UnknownPolicyError
    from acevis.eval.recording import RecordingUnavailableError
    from acevis.eval.runner import PolicySetupError, ResumeMismatchError, evaluate, resolve_policy_configs
    from acevis.eval.spec import EvalConfig
    from acevis.eval.worker import WorkerSetupError
    from acevis.executors import WorkerCrashedError

    names = [n.strip() for n in args.policies.split(",") if n.strip()]
    preset_name = args.preset
    if args.preset:
        try:
            apply_preset(args, names)
        except UnknownPolicyError as e:
            return _err(str(e))
    try:
        policy_configs = resolve_policy_configs(names, args.policy_arg)
    except UnknownPolicyError as e:
        return _err(str(e))
    except ValueError as e:
        return _err(str(e))
    loop = config_from_args(LoopConfig, args)
    from acevis.presets import threshold_hint

    hint = threshold_hint(loop.q_min, [str(getattr(c, "detector", "")) for c in policy_configs.values()], preset_name)
    if hint and not args.quiet:
        print(f"acevis eval: {hint}", file=sys.stderr)
    from acevis.eval.runner import EVAL_SOURCE_KINDS
    from acevis.sources import SourceSpecError, parse_source

    try:
        source = parse_source(args.source, EVAL_SOURCE_KINDS)
    except SourceSpecError as e:
        return _err(f"--source: {e}")
    sim: dict[str, Any] | None = None
    if source.kind == "sim":
        try:
            from acevis.sim.config import SimConfig
        except ModuleNotFoundError:
            return _err("the SAPIEN layer (acevis.sim) is not available; install acevis[sim]")
        sim = config_to_dict(config_from_args(SimConfig, args, prefix="sim-"))
    try:
        cfg = EvalConfig(policies=names, episodes=args.episodes, seed_base=args.seed_base, workers=args.workers,
                         ray=args.ray, log=args.log, log_format=args.log_format, loop=loop, source=args.source, source_config=sim,
                         policy_configs=policy_configs, retry_errors=args.retry_errors,
                         torch_threads=args.torch_threads)
    except ValueError as e:
        return _err(str(e))
    from acevis.config import prepare_out_dir

    prepare_out_dir(args.out)  # a file or an uncreatable path: one line (ConfigError), before any work
    try:
        factory = None if source.kind == "sim" else source.factory()  # sim: from cfg.source_config
        res = evaluate(cfg, args.out, source_factory=factory, progress=not (args.no_progress or args.quiet),
                       max_new=args.max_new, command=command_line(args))
    except (ResumeMismatchError, RecordingUnavailableError, PolicySetupError) as e:
        return _err(str(e))
    except (WorkerCrashedError, WorkerSetupError) as e:
        print(f"acevis eval: {e}", file=sys.stderr)
        return 1
    if res.report is not None:
        print(markdown_table(res.report.summaries), end="")
    if not args.quiet:
        state = "interrupted" if res.interrupted else ("stopped at --max-new" if res.skipped else "done")
        print(f"{state}: {len(res.new_rows)} new episodes ({res.n_existing} already there, "
              f"{len(res.skipped)} still missing) in {res.wall_time:.0f} s -> {res.out_dir}/episodes.csv, "
              f"table.md, table.csv" + (", " + ", ".join(p.name for p in res.report.plots) if res.report else ""))
    return 130 if res.interrupted else 0
