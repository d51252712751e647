"""Write a simulated episode as a ROS 2 bag (MCAP), as if recorded on the real robot.

The bag holds what `ros2 bag record -s mcap` would have captured from a RealSense on a Panda:
sensor_msgs/Image depth (16UC1 mm by default, or 32FC1 m), sensor_msgs/CameraInfo, /tf
(panda_link0 -> panda_hand at every frame) and /tf_static (panda_hand -> camera optical frame),
plus the grasp outcome and the target bbox (so `acevis run --source bag:...` needs no --bbox).
Replay it with the same engine: `acevis run --source bag:OUT --policy fixed-traj`. The episode
runs on `--source` (default sim; or MODULE:FACTORY, see acevis/sources.py); the work is
acevis.bag.export.export_session.

--views episode: the views the policy took; candidates: the initial view and every reachable
candidate view around the target (Breyer et al.'s sphere), seen before the episode; both
(default): the episode's views, then the candidates.

examples:
  acevis export-bag --seed 0 --out recordings/session.mcap
  acevis export-bag --policy breyer-ig --seed 3 --encoding 32FC1 --out out/session3   (rosbag2 folder)
  acevis export-bag --seed 0 --out out/s0.mcap --record out/s0                        (+ episode.rrd/.mcap)
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

DEFAULT_POLICY = "fixed-traj"
EXPORT_SOURCE_KINDS = ("sim", "factory")
"""Sources an episode can be exported from (a recorded bag is already one)."""


def add_arguments(p: argparse.ArgumentParser) -> None:
    from acevis.bag.export import EXPORT_VIEWS
    from acevis.config import add_config_arguments, non_negative_int
    from acevis.core.loop import LoopConfig
    from acevis.sources import describe_sources

    p.add_argument("--out", required=True, help="the bag: a .mcap file, or a folder (rosbag2 layout with metadata.yaml)")
    p.add_argument("--policy", default=DEFAULT_POLICY, help=f"policy that drives the episode (default {DEFAULT_POLICY})")
    p.add_argument("--policy-arg", action="append", default=[], metavar="KEY=VALUE",
                   help="a policy parameter (repeatable), e.g. n_views=6")
    p.add_argument("--seed", type=non_negative_int, default=0, help="scene seed >= 0 (default 0)")
    p.add_argument("--source", default="sim", metavar="SPEC",
                   help="where the episode runs (default sim): " + describe_sources(EXPORT_SOURCE_KINDS).replace("%", "%%"))
    p.add_argument("--views", choices=EXPORT_VIEWS, default="both",
                   help="which views go into the bag (default both)")
    p.add_argument("--encoding", choices=("16UC1", "32FC1"), default="16UC1",
                   help="depth encoding: 16UC1 millimetres (RealSense, default) or 32FC1 metres")
    p.add_argument("--record", default=None, metavar="DIR",
                   help="also write the simulated episode's episode.rrd and episode.mcap to DIR")
    p.add_argument("--no-outcome", action="store_true", help="leave the grasp outcome out of the bag")
    p.add_argument("--force", action="store_true", help="replace an existing bag at --out (default: refuse)")
    add_config_arguments(p, LoopConfig, title="closed loop")
    from acevis.sim.config import SimConfig

    add_config_arguments(p, SimConfig, prefix="sim-", title="simulation (--source sim)")


def main(args: argparse.Namespace) -> int:
    from acevis.bag.export import export_session
    from acevis.config import ConfigError, config_from_args, config_to_dict
    from acevis.core.loop import LoopConfig
    from acevis.core.policies import UnknownPolicyError, make_policy, parse_policy_args
    from acevis.sources import SourceSpecError, parse_source

    t0 = time.perf_counter()
    out = Path(args.out)
    if out.exists() and not args.force and (out.is_file() or any(out.iterdir())):
        print(f"acevis export-bag: {out} exists (a recording would be overwritten): choose another --out, or "
              "--force to replace it", file=sys.stderr)
        return 2
    from acevis.config import prepare_out_dir

    prepare_out_dir(out.parent)  # unwritable: one line (ConfigError), before the simulation
    if out.exists() and args.force:
        if out.is_dir() and not (out / "metadata.yaml").exists():
            print(f"acevis export-bag: --force: {out} is a folder but not a rosbag2 bag (no metadata.yaml): "
                  "not removing it", file=sys.stderr)
            return 2
        import shutil

        if out.is_dir():
            shutil.rmtree(out)
        else:
            out.unlink()
    try:
        source_spec = parse_source(args.source, EXPORT_SOURCE_KINDS)
    except SourceSpecError as e:
        print(f"acevis export-bag: --source: {e}", file=sys.stderr)
        return 2
    try:
        over = parse_policy_args(args.policy, args.policy_arg)
    except ConfigError as e:
        print(f"acevis export-bag: --policy-arg: {e}", file=sys.stderr)
        return 2
    except UnknownPolicyError as e:
        print(f"acevis export-bag: {e}", file=sys.stderr)
        return 2
    try:
        policy = make_policy(args.policy, **over)
    except ValueError as e:
        print(f"acevis export-bag: {e}", file=sys.stderr)
        return 2
    loop_cfg = config_from_args(LoopConfig, args)
    run_config = {"command": "export-bag", "policy": args.policy, "seed": args.seed, "views": args.views,
                  "loop": config_to_dict(loop_cfg)}
    options = None
    if source_spec.kind == "sim":
        from acevis.sim.config import SimConfig

        options = config_from_args(SimConfig, args, prefix="sim-")
        run_config["sim"] = config_to_dict(options)
    else:
        run_config["source"] = source_spec.text
    source = source_spec.factory(options)()
    try:
        res = export_session(source, policy, args.seed, args.out, views=args.views, encoding=args.encoding,
                             loop_config=loop_cfg, record_dir=args.record, outcome=not args.no_outcome,
                             run_config=run_config)
    finally:
        source.close()
    size = res.path.stat().st_size / 1e6
    extra = f" | episode recordings in {res.episode_dirs[0]}" if res.episode_dirs else ""
    print(f"{res.path} | {res.n_frames} depth frames ({args.encoding}), {res.n_episode_views} from the episode | "
          f"outcome {res.outcome} | {size:.1f} MB | {time.perf_counter() - t0:.1f} s{extra}")
    return 0
