"""Run one closed-loop episode and record everything it thought.

The source (`--source`, the kinds of :mod:`acevis.sources`) is the SAPIEN Panda scene (default),
a recorded ROS 2 bag (`bag:PATH`; `--bbox` unless the bag stores one) or an importable factory
(`MODULE:FACTORY`). The episode is written to OUT/episode.rrd (Rerun) and OUT/episode.mcap
(Foxglove/MCAP), plus OUT/config.json (the resolved configuration), and a one-line summary is
printed. Policy parameters appear below once a policy is chosen:
`acevis run --policy breyer-ig --help`.

examples:
  acevis run --policy breyer-ig --seed 0 --out out/ep0
  acevis run --policy top-view --seed 3 --no-mcap
  acevis run --policy breyer-ig --policy-arg n_azimuth=6     (the same as --n-azimuth 6)
  acevis run --policy ace-nbv --preset table1 --seed 3      (the setting of our Table 1)
  acevis run --source bag:recordings/session.mcap --bbox 0.45,-0.05,0.0,0.55,0.05,0.1
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from acevis.sources import SourceSpec

DEFAULT_POLICY = "breyer-ig"


def _peek(argv: list[str] | None, flag: str, default: str) -> str:
    argv = argv or []
    for i, a in enumerate(argv):
        if a == flag and i + 1 < len(argv):
            return argv[i + 1]
        if a.startswith(flag + "="):
            return a.split("=", 1)[1]
    return default


def add_arguments(p: argparse.ArgumentParser, argv: list[str] | None = None) -> None:
    from acevis.config import add_config_arguments, float_in, non_negative_int
    from acevis.core.loop import LoopConfig
    from acevis.core.policies import get_spec, policy_specs
    from acevis.sources import describe_sources
    from acevis.viewer.access import port_number

    specs = policy_specs()
    p.add_argument("--policy", default=DEFAULT_POLICY, metavar="NAME",
                   help=f"NBV policy (default {DEFAULT_POLICY}): " + ", ".join(specs))
    p.add_argument("--seed", type=non_negative_int, default=0, help="scene seed >= 0 (same seed, same scene; default 0)")
    p.add_argument("--out", default=None, help="output folder (default out/<policy>-seed<seed>)")
    p.add_argument("--source", default="sim", metavar="SPEC",
                   help="where the episode runs (default sim): " + describe_sources().replace("%", "%%"))
    p.add_argument("--rrd", action=argparse.BooleanOptionalAction, default=True, help="write episode.rrd (Rerun)")
    p.add_argument("--mcap", action=argparse.BooleanOptionalAction, default=True, help="write episode.mcap")
    p.add_argument("--view", action="store_true", help="stream the episode live into the Viser app")
    p.add_argument("--port", type=port_number, default=8080, help="viewer port with --view (default 8080)")
    p.add_argument("--quiet", action="store_true", help="print only the summary line")
    from acevis.presets import add_preset_argument

    add_preset_argument(p)
    p.add_argument("--policy-arg", action="append", default=[], metavar="KEY=VALUE",
                   help="a policy parameter, as in eval and export-bag (repeatable; applied after the policy's "
                        "own options below), e.g. n_azimuth=6")
    bag = p.add_argument_group("recorded session (--source bag:PATH)")
    bag.add_argument("--bbox", default=None, help="target bbox x0,y0,z0,x1,y1,z1 in the base frame (metres); default: the one stored in the bag")
    bag.add_argument("--depth-topic", default=None, help="depth topic: sensor_msgs/Image, or CompressedImage in "
                     "image_transport compressedDepth (TOPIC/compressedDepth is used when only that was recorded); "
                     "default /camera/depth/image_rect_raw, else the bag's only depth topic (said in one line)")
    bag.add_argument("--info-topic", default=None, help="sensor_msgs/CameraInfo topic; default "
                     "/camera/depth/camera_info, else the bag's only CameraInfo or the one beside the depth topic")
    bag.add_argument("--camera-frame", default=None, help="optical frame of the depth camera")
    bag.add_argument("--base-frame", default=None, help="robot base / world frame")
    bag.add_argument("--tf-tolerance", type=float_in(0.0, 10.0, unit="s"), default=0.05, metavar="SECONDS",
                     help="how far from a /tf sample a depth frame's pose may be taken (default 0.05 s); frames "
                     "beyond it are skipped and counted. `acevis inspect-bag PATH` shows what a bag offers")
    bag.add_argument("--allow-truncated", action="store_true",
                     help="use the frames before the damage of a truncated or corrupt bag (warns how much is "
                     "dropped); without it such a bag is refused (repair it with `acevis recover PATH`)")
    add_config_arguments(p, LoopConfig, title="closed loop")
    try:
        from acevis.sim.config import SimConfig

        add_config_arguments(p, SimConfig, prefix="sim-", title="simulation (--source sim)")
    except ModuleNotFoundError:
        pass
    name = _peek(argv, "--policy", DEFAULT_POLICY)
    if name in specs:
        spec = get_spec(name)
        add_config_arguments(p, spec.config_cls, title=f"policy {name}")


def build_source(args: argparse.Namespace, spec: SourceSpec | None = None) -> Any:
    """The source of ``--source`` (``spec``: it parsed already) with its options: the SAPIEN
    scene's --sim-* options, a bag's --bbox/--*-topic/--*-frame/--tf-tolerance/--allow-truncated."""
    import dataclasses

    from acevis.commands.options import parse_bbox
    from acevis.config import config_from_args
    from acevis.sources import BagOptions, parse_source

    spec = spec or parse_source(args.source)
    if spec.kind == "sim":
        from acevis.sim.config import SimConfig

        return spec.factory(config_from_args(SimConfig, args, prefix="sim-"))()
    if spec.kind != "bag":
        return spec.factory()()
    from acevis.bag.writer import BagTopics

    bbox = parse_bbox(args.bbox) if args.bbox else None
    over = {k: getattr(args, k) for k in ("depth_topic", "info_topic", "camera_frame", "base_frame") if getattr(args, k)}
    topics = dataclasses.replace(BagTopics(), **over, camera_frame_required=bool(args.camera_frame))
    options = BagOptions(target_bbox=bbox, topics=topics, tf_tolerance_s=args.tf_tolerance,
                         allow_truncated=args.allow_truncated)
    try:
        source = spec.factory(options)()
    except ValueError as e:
        msg = str(e).replace("Pass allow_truncated=True to use them", "Pass --allow-truncated to use them")
        raise SystemExit(f"acevis run: {msg}".replace("(mcap recover)", "(acevis recover PATH)")) from e
    if args.allow_truncated:
        warn_truncated_bag(Path(spec.arg), source.depth_topic)
    return source


def warn_truncated_bag(path: Path, depth_topic: str, prog: str = "acevis run") -> list[str]:
    """With --allow-truncated: one warning per damaged file of the bag, naming what is dropped."""
    from acevis.record.recover import damage_notes

    notes = damage_notes(path, depth_topic)
    for n in notes:
        print(f"{prog}: warning: {n}", file=sys.stderr, flush=True)
    return notes


def main(args: argparse.Namespace) -> int:
    from rich.console import Console

    from acevis.config import ConfigError, config_from_args, config_to_dict, prepare_out_dir
    from acevis.core.loop import LoopConfig, run_episode
    from acevis.core.policies import UnknownPolicyError, get_spec, make_policy, parse_policy_args
    from acevis.core.protocols import UnreachableViewError
    from acevis.provenance import provenance
    from acevis.sources import SourceSpecError, parse_source

    console = Console(stderr=True, quiet=args.quiet)
    try:
        spec = get_spec(args.policy)
    except UnknownPolicyError as e:
        print(f"acevis run: {e}", file=sys.stderr)
        return 2
    try:
        source_spec = parse_source(args.source)
    except SourceSpecError as e:
        print(f"acevis run: --source: {e}", file=sys.stderr)
        return 2
    preset_over: dict[str, Any] = {}
    if args.preset:
        from acevis.presets import apply_loop, get_preset, policy_values

        preset = get_preset(args.preset)
        explicit: set[str] = getattr(args, "explicit_options", set())
        apply_loop(preset, args, explicit)
        preset_over = {k: v for k, v in policy_values(preset, spec.config_cls, name=args.policy).items() if k not in explicit}
    loop_cfg = config_from_args(LoopConfig, args)
    try:
        over = {**preset_over, **parse_policy_args(args.policy, args.policy_arg)}
    except ConfigError as e:
        print(f"acevis run: --policy-arg: {e}", file=sys.stderr)
        return 2
    policy_cfg: Any = config_from_args(spec.config_cls, args, **over)
    from acevis.presets import threshold_hint

    hint = threshold_hint(loop_cfg.q_min, [str(getattr(policy_cfg, "detector", ""))], args.preset)
    if hint:
        console.print(hint, style="yellow", highlight=False)
    out = prepare_out_dir(args.out or f"out/{args.policy}-seed{args.seed}")
    t0 = time.perf_counter()
    from acevis.core.model.checkpoint import CheckpointError

    try:
        policy = make_policy(args.policy, policy_cfg)
    except (CheckpointError, ValueError, FileNotFoundError) as e:
        print(f"acevis run: policy {args.policy}: {e}", file=sys.stderr)
        return 2
    with console.status("starting the source ..."):
        source = build_source(args, source_spec)
    run_config = {
        "command": "run",
        "policy": args.policy,
        "seed": args.seed,
        "source": args.source,
        "preset": args.preset,
        "loop": config_to_dict(loop_cfg),
        "policy_config": config_to_dict(policy_cfg),
        "sim": config_to_dict(getattr(source, "config", None)) if getattr(source, "config", None) is not None else None,
    }
    (out / "config.json").write_text(json.dumps(run_config, indent=2))

    from acevis.record import make_sinks

    sinks = make_sinks(out, [k for k, on in (("rrd", args.rrd), ("mcap", args.mcap)) if on], threaded=True)
    from acevis.core.protocols import MultiSink

    live = None
    files_sinks = sinks
    if args.view:
        from acevis.viewer.live import LiveViewer

        live = LiveViewer(port=args.port)
        console.print(f"live viewer at {live.url}")
        sinks = MultiSink([files_sinks, live])

    status = console.status(f"{args.policy} seed {args.seed}: resetting the scene ...")
    status.start()

    def on_step(rec: Any) -> None:
        status.update(
            f"{args.policy} seed {args.seed}: step {rec.step + 1}/{loop_cfg.t_max}, "
            f"best q {rec.best_quality:.2f}, {rec.stop_reason.value}"
        )

    from acevis.bag.reader import BagError  # a recorded frame that does not decode, found mid-episode

    try:
        result = run_episode(source, policy, args.seed, sinks, loop_cfg, run_config, provenance(), on_step)
    except (UnreachableViewError, BagError) as e:
        status.stop()
        print(f"acevis run: {e}", file=sys.stderr)
        return 1
    finally:
        status.stop()
        files_sinks.close()  # the recordings are complete here, on every exit path
        source.close()
        if live is not None and sys.exc_info()[0] is not None:
            live.close()
    end = result.end
    files = [str(out / n) for n, on in (("episode.rrd", args.rrd), ("episode.mcap", args.mcap)) if on]
    print(
        f"{end.outcome.value} | {args.policy} seed {args.seed} | views {end.n_views} | "
        f"stop {end.stop_reason.value} | best q {end.info.get('best_quality', 0.0):.2f} | "
        f"planning {end.planning_time:.2f} s | episode {end.total_time:.1f} s | wall {time.perf_counter() - t0:.1f} s | "
        + " ".join(files),
        flush=True,
    )
    if live is not None:
        live.close()  # keeps the page up until Ctrl-C when run from a terminal
    return 0
