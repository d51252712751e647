"""The ``acevis`` command: a thin dispatcher to subcommands in :mod:`acevis.commands`.

Each subcommand module defines ``add_arguments(parser)`` and ``main(args) -> int``; heavy imports
happen inside ``main`` so that ``acevis --help`` is instant.
"""

from __future__ import annotations

import argparse
import importlib
import inspect
import sys

COMMANDS: dict[str, tuple[str, str]] = {
    "run": ("acevis.commands.run", "run one closed-loop episode (SAPIEN scene or recorded bag), write .rrd/.mcap"),
    "eval": ("acevis.commands.evaluate", "batch-evaluate policies over seeded scenes: table, CSV, plots"),
    "compare": ("acevis.commands.compare", "compare evaluation runs paired on shared seeds; re-read them at other q_min"),
    "view": ("acevis.commands.view", "open recordings in the Viser web app; query imagined affordances"),
    "datagen": ("acevis.commands.datagen", "generate ground-truth grasp data in SAPIEN for training"),
    "train": ("acevis.commands.train", "train the ACE-NBV model on generated data"),
    "train-6dof": ("acevis.commands.train_6dof", "train the 6-DoF grasp detector of the baselines (GIGA-style) on the same data"),
    "calibrate": ("acevis.commands.calibrate", "fit the model's grasp-quality calibration against physics trials"),
    "bench": ("acevis.commands.bench", "performance benchmarks (TSDF, rendering, grasps, model, logging)"),
    "export-bag": ("acevis.commands.export_bag", "write a simulated episode as a ROS 2 bag (MCAP)"),
    "inspect-bag": ("acevis.commands.inspect_bag", "what a recorded ROS 2 bag offers before a run: topics, TF, usable frames"),
    "policies": ("acevis.commands.policies", "list the NBV policies and their parameters"),
    "scenes": ("acevis.commands.scenes", "the scene sets (packed, the hard families): list, check with the physics oracle, draw"),
    "recover": ("acevis.commands.recover", "rewrite the .mcap/.rrd of a killed run as complete, readable files"),
}

USER_ERRORS: tuple[str, ...] = (
    "acevis.config:ConfigError", "acevis.eval.store:EpisodeStoreError", "acevis.eval.runs:RunError",
    "acevis.eval.runner:ResumeMismatchError", "acevis.eval.runner:PolicySetupError",
    "acevis.core.model.checkpoint:CheckpointError", "acevis.core.policies.learned:VariantMismatchError",
    "acevis.core.policies:UnknownPolicyError", "acevis.train.dataset:DatasetError", "acevis.record.recover:RecoverError",
    "acevis.record.serialize:RecordFormatError", "acevis.bag.reader:BagError", "acevis.sim.hard_scenes:SceneSetError",
    "acevis.eval.thresholds:ThresholdError", "acevis.viewer.evaluation:EvalFolderError",
    "acevis.viewer.episodes:RecordingError", "acevis.core.tsdf:DepthImageError",
)
"""The project's own error types: a command that raises one prints one line and exits 2 (the error
boundary of every command); anything else is a bug and keeps its traceback."""


def user_error_types() -> tuple[type, ...]:
    """The classes of :data:`USER_ERRORS` whose modules are loaded (an exception of a type whose
    module was never imported cannot have been raised), without importing anything."""
    out = []
    for entry in USER_ERRORS:
        mod, _, name = entry.partition(":")
        cls = getattr(sys.modules.get(mod), name, None)
        if isinstance(cls, type):
            out.append(cls)
    return tuple(out)


EPILOG = """examples:
  acevis run --policy breyer-ig --seed 0 --out out/ep0     one episode on the SAPIEN scene
  acevis run --source bag:recordings/session.mcap --bbox ...  the same engine on a recorded session
  acevis eval --policies top-view,breyer-ig --episodes 20 --out out/eval
  acevis view out/ep0/episode.mcap                          replay in the browser
  acevis <command> --help                                   options of one command
"""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="acevis",
        description="Affordance-driven next-best-view planning for grasping (ACE-NBV): simulate, "
        "record, evaluate and inspect what the engine thought.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    from acevis import __version__

    parser.add_argument("--version", action="version", version=f"acevis {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (_module, summary) in COMMANDS.items():
        sub.add_parser(name, help=summary, add_help=False)
    return parser


def _command_parser(name: str, argv: list[str]) -> tuple[argparse.ArgumentParser, object]:
    module_name, summary = COMMANDS[name]
    module = importlib.import_module(module_name)
    doc = (module.__doc__ or summary).strip()
    p = argparse.ArgumentParser(
        prog=f"acevis {name}", description=doc, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    add = module.add_arguments  # type: ignore[attr-defined]
    if "argv" in inspect.signature(add).parameters:  # options that depend on others (e.g. --policy)
        add(p, argv=argv)
    else:
        add(p)
    return p, module


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    if not argv or argv[0] in ("-h", "--help"):
        parser.print_help()
        return 0
    if argv[0] == "--version":
        parser.parse_args(argv)
    name = argv[0]
    if name not in COMMANDS:
        close = [c for c in COMMANDS if c.startswith(name[:2])]
        hint = f" (did you mean {', '.join(close)}?)" if close else ""
        parser.error(f"unknown command {name!r}{hint}; commands: {', '.join(COMMANDS)}")
    try:
        sub, module = _command_parser(name, argv[1:])
    except ModuleNotFoundError as e:
        if e.name and e.name.startswith("acevis.commands"):
            print(f"acevis {name}: not available in this version", file=sys.stderr)
            return 2
        raise
    args = sub.parse_args(argv[1:])
    from acevis.config import ConfigError, explicit_dests

    if getattr(args, "preset", None):  # what the command line set itself wins over the preset
        args.explicit_options = explicit_dests(sub, argv[1:])

    try:
        return int(module.main(args) or 0)  # type: ignore[attr-defined]
    except ConfigError as e:  # a bad value: one line naming it, no traceback
        print(f"acevis {name}: error: {e}", file=sys.stderr)
        return 2
    except Exception as e:
        if not isinstance(e, user_error_types()):
            raise
        print(f"acevis {name}: error: {str(e).strip() or type(e).__name__}", file=sys.stderr)
        return 2


def entrypoint() -> None:
    """Console-script entry point."""
    try:
        sys.exit(main())
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        sys.exit(130)
