"""The scene sets of the SAPIEN source: list them, check the hard families with the physics oracle,
and draw them.

A scene set is what `--sim-scenes` takes on `acevis run` / `eval` / `export-bag`: packed (the random
packed clutter of Table 1), hard (the five hard families of Table 2, seed s -> family s % 5) or
hard:FAMILY (one family). `check` runs the datagen labeller's grasp trials (floating hand, the
source's lift and pre-grasp) on each instance an evaluation would get, from rings of views 0-75 deg
from vertical, and reports per family how often a grasp of the target exists at all and how often
one from above (<= 15 deg) does; a family counts when the first is >= 90 % and the second <= 30 %.
It is resumable: OUT/oracle.csv keeps every instance checked. `arm-check` executes the floating
hand's successful grasps of each ring (0-60 deg) with the Panda arm from the same settled state and
reports per tilt how many the arm still lifts, and why the others fail (OUT/arm_check.csv, .md,
.png); it also tries the ACE network's best grasp from one view of each ring (a random azimuth, or
with --view-choice imagined the ring's view it imagines best), and --view-oracle asks the oracle of
that very view.

examples:
  acevis scenes                                       the scene sets and families
  acevis scenes check --episodes 300 --out runs/oracle   the instances of `acevis eval --preset table2 --episodes 300`
  acevis scenes check --scenes hard:shelf --episodes 10 --out out/shelf
  acevis scenes arm-check --episodes 60 --out runs/arm_check   the arm against the floating hand, per tilt
  acevis scenes arm-check --episodes 100 --view-oracle --view-choice imagined --out runs/arm_check_imagined
  acevis scenes pictures --out docs/results/table2/families.png
  acevis run --preset table2 --sim-scenes hard:shelf --seed 1000000   one hard episode (then acevis view)
"""

from __future__ import annotations

import argparse
import sys


def add_arguments(p: argparse.ArgumentParser) -> None:
    from acevis.config import float_in, int_at_least
    from acevis.eval.spec import DEFAULT_SEED_BASE
    from acevis.train.arm_check import ARM_CHECK_SEED_BASE

    sub = p.add_subparsers(dest="action", metavar="ACTION")
    sub.add_parser("list", help="the scene sets and the hard families (the default)")
    check = sub.add_parser("check", help="the physics oracle on each instance: a grasp exists? one from above?")
    check.add_argument("--scenes", default="hard", help="scene set (default hard: all five families)")
    check.add_argument("--episodes", type=int_at_least(1), default=300, metavar="N",
                       help="instances: seeds SEED_BASE .. SEED_BASE+N-1, as `acevis eval --episodes N` (default 300)")
    check.add_argument("--seed-base", type=int_at_least(0), default=DEFAULT_SEED_BASE, metavar="S",
                       help=f"seed of instance 0 (default {DEFAULT_SEED_BASE}, as acevis eval)")
    check.add_argument("--lift-height", type=float_in(0.0, 0.3, lo_open=True, unit="m"), default=0.05, metavar="M",
                       help="lift (m) a trial must achieve (default 0.05, as --preset table2)")
    check.add_argument("--workers", type=int_at_least(1), default=2, metavar="W", help="processes (default 2)")
    check.add_argument("--out", default="out/oracle", metavar="DIR", help="output folder (default out/oracle)")
    arm = sub.add_parser("arm-check", help="the floating hand's successful grasps executed by the arm, per approach tilt")
    arm.add_argument("--scenes", default="packed", help="scene set (default packed: Table 1's clutter)")
    arm.add_argument("--episodes", type=int_at_least(1), default=60, metavar="N", help="instances (default 60)")
    arm.add_argument("--seed-base", type=int_at_least(0), default=ARM_CHECK_SEED_BASE, metavar="S",
                     help=f"seed of instance 0 (default {ARM_CHECK_SEED_BASE}, outside every evaluation's seeds)")
    arm.add_argument("--lift-height", type=float_in(0.0, 0.3, lo_open=True, unit="m"), default=0.10, metavar="M",
                     help="lift (m) both must achieve (default 0.10, as --preset table1; table2 uses 0.05)")
    arm.add_argument("--per-ring", type=int_at_least(1), default=3, metavar="K",
                     help="successful hand grasps per tilt the arm executes (default 3)")
    arm.add_argument("--hand-approach", choices=("fail", "push"), default="fail",
                     help="the floating hand on a contact on the way in: fail (as the datagen labels, VGN) or push "
                     "(goes on as the arm does; the lift decides)")
    arm.add_argument("--checkpoint", default=None, metavar="PT",
                     help="the model leg's network (default: the shipped ace_nbv.pt)")
    arm.add_argument("--oracle-from", default=None, metavar="DIR",
                     help="an arm-check folder with the same seeds and settings: reuse its oracle and arm-of-the-hand "
                     "columns and run only the model leg, on the same views (compares two checkpoints quickly)")
    arm.add_argument("--clear-pregrasp", action="store_true",
                     help="the model leg keeps only grasps whose pre-grasp arm is clear of the fused map (as "
                     "--clear-pregrasp on acevis eval)")
    arm.add_argument("--view-choice", choices=("random", "imagined"), default="random",
                     help="the model leg's view of each ring: a random azimuth (default), or the ring's azimuth with "
                     "the best imagined grasp quality from the initial view (ACE-NBV's choice, restricted to the ring)")
    arm.add_argument("--view-oracle", action="store_true",
                     help="also the oracle of the model's own view: the labeller's floating hand on that one view with "
                     "a ring's trial budget, so 'a grasp exists' is asked of the side the model saw (slower)")
    arm.add_argument("--view-copies", type=int_at_least(1), default=8, metavar="K",
                     help="with --view-oracle: tries of the model's view, 16 fresh centres each (default 8: a ring's "
                     "budget; more checks that the oracle has found what there is)")
    arm.add_argument("--workers", type=int_at_least(1), default=2, metavar="W", help="processes (default 2)")
    arm.add_argument("--out", default="out/arm_check", metavar="DIR", help="output folder (default out/arm_check)")
    pics = sub.add_parser("pictures", help="one instance of each family from the initial view and from the side (PNG)")
    pics.add_argument("--seed", type=int_at_least(0), default=DEFAULT_SEED_BASE, metavar="S",
                      help="the first family's seed; family k uses the k-th seed after it of that family")
    pics.add_argument("--out", default="out/families.png", metavar="FILE.png", help="output image")


def main(args: argparse.Namespace) -> int:
    action = args.action or "list"
    if action == "list":
        return _list()
    if action == "check":
        return _check(args)
    if action == "arm-check":
        return _arm_check(args)
    return _pictures(args)


def _list() -> int:
    from acevis.sim import hard_scenes

    print("scene sets (--sim-scenes): " + ", ".join(hard_scenes.scene_set_names()))
    doc = hard_scenes.__doc__ or ""
    start = doc.index("=====")
    end = doc.index("\n\n", doc.index("=====", doc.index("=====", start + 1) + 1))
    print("\n" + doc[start:end].strip())
    return 0


def _err(msg: str) -> int:
    print(f"acevis scenes: {msg}", file=sys.stderr)
    return 2


def _check(args: argparse.Namespace) -> int:
    from acevis.config import ConfigError, prepare_out_dir
    from acevis.sim.hard_scenes import SceneSetError, check_scene_set
    from acevis.train.oracle_run import run_oracle, write_oracle_report

    try:
        check_scene_set(args.scenes)
        if args.scenes == "packed":
            raise SceneSetError("the oracle check is for the hard scene sets (hard, hard:FAMILY), not packed")
        out = prepare_out_dir(args.out)
    except (SceneSetError, ConfigError) as e:
        return _err(str(e))
    seeds = list(range(args.seed_base, args.seed_base + args.episodes))
    run_oracle(args.scenes, seeds, out, lift_height=args.lift_height, workers=args.workers)
    report = write_oracle_report(out)
    print(report.read_text())
    return 0


def _arm_check(args: argparse.Namespace) -> int:
    from acevis.config import ConfigError, prepare_out_dir
    from acevis.sim.hard_scenes import SceneSetError, check_scene_set
    from acevis.train.arm_check import ArmCheckSpec, run_arm_check, write_arm_check_report

    try:
        check_scene_set(args.scenes)
        out = prepare_out_dir(args.out)
    except (SceneSetError, ConfigError) as e:
        return _err(str(e))
    if args.checkpoint is not None:
        from acevis.core.model.checkpoint import CheckpointError, read_metadata

        try:
            read_metadata(args.checkpoint)
        except CheckpointError as e:
            return _err(f"--checkpoint: {e}")
    spec = ArmCheckSpec(args.scenes, args.lift_height, args.per_ring, hand_approach=args.hand_approach,
                        checkpoint=args.checkpoint, oracle_from=args.oracle_from, clear_pregrasp=args.clear_pregrasp,
                        view_oracle=args.view_oracle, view_copies=args.view_copies,
                        view_choice=args.view_choice)
    try:
        run_arm_check(spec, list(range(args.seed_base, args.seed_base + args.episodes)), out, workers=args.workers)
    except ValueError as e:
        return _err(str(e))
    print(write_arm_check_report(out).read_text())
    return 0


def _pictures(args: argparse.Namespace) -> int:
    from pathlib import Path

    from acevis.sim.scene_pictures import family_pictures

    out = Path(args.out)
    if out.suffix.lower() != ".png":
        return _err(f"--out must be a .png file, got {args.out!r}")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        return _err(f"--out: cannot create {out.parent} ({e.strerror})")
    family_pictures(out, args.seed)
    print(f"wrote {out}")
    return 0
