"""Write a simulated episode as a ROS 2 bag (MCAP), as if recorded on the real robot.

The bag holds what `ros2 bag record -s mcap` would have captured from a RealSense on a Panda:
sensor_msgs/Image depth (16UC1 mm by default, or 32FC1 m), sensor_msgs/CameraInfo, /tf
(panda_link0 -> panda_hand at every frame) and /tf_static (panda_hand -> camera optical frame),
plus the grasp outcome and the target bbox (so `acevis run --source bag:...` needs no --bbox).
Replay it with the same engine: `acevis run --source bag:OUT --policy fixed-traj`.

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
from dataclasses import dataclass
from pathlib import Path
from typing import Any

DEFAULT_POLICY = "fixed-traj"


def add_arguments(p: argparse.ArgumentParser) -> None:
    from acevis.config import add_config_arguments, non_negative_int
    from acevis.core.loop import LoopConfig

    p.add_argument("--out", required=True, help="the bag: a .mcap file, or a folder (rosbag2 layout with metadata.yaml)")
    p.add_argument("--policy", default=DEFAULT_POLICY, help=f"policy that drives the episode (default {DEFAULT_POLICY})")
    p.add_argument("--policy-arg", action="append", default=[], metavar="KEY=VALUE",
                   help="a policy parameter (repeatable), e.g. n_views=6")
    p.add_argument("--seed", type=non_negative_int, default=0, help="scene seed >= 0 (default 0)")
    p.add_argument("--views", choices=("episode", "candidates", "both"), default="both",
                   help="which views go into the bag (default both)")
    p.add_argument("--encoding", choices=("16UC1", "32FC1"), default="16UC1",
                   help="depth encoding: 16UC1 millimetres (RealSense, default) or 32FC1 metres")
    p.add_argument("--record", default=None, metavar="DIR",
                   help="also write the simulated episode's episode.rrd and episode.mcap to DIR")
    p.add_argument("--no-outcome", action="store_true", help="leave the grasp outcome out of the bag")
    add_config_arguments(p, LoopConfig, title="closed loop")
    from acevis.sim.config import SimConfig

    add_config_arguments(p, SimConfig, prefix="sim-", title="simulation")


@dataclass
class ExportResult:
    path: Path
    n_frames: int
    n_episode_views: int
    outcome: str
    episode_dirs: list[Path]


def export_session(
    source: Any,
    policy: Any,
    seed: int,
    out: str | Path,
    *,
    views: str = "both",
    encoding: str = "16UC1",
    loop_config: Any = None,
    record_dir: str | Path | None = None,
    outcome: bool = True,
    run_config: dict[str, Any] | None = None,
) -> ExportResult:
    """Run one episode of ``policy`` on ``source`` (any Source) and write its views as a ROS 2 bag.

    ``views``: "episode", "candidates" (the initial view and every reachable candidate view, seen
    on the freshly reset scene) or "both". Returns where the bag went and what it holds.
    """
    import numpy as np

    from acevis.core.loop import LoopConfig, run_episode
    from acevis.core.protocols import ListSink, MultiSink, Sink
    from acevis.core.views import breyer_candidate_views
    from acevis.provenance import provenance
    from acevis.record.bag import write_bag

    if views not in ("episode", "candidates", "both"):
        raise ValueError(f"views must be episode, candidates or both, got {views!r}")
    extra = []
    if views in ("candidates", "both"):
        setup = source.reset(seed)
        wanted = np.concatenate([setup.T_world_cam0[None], breyer_candidate_views(setup.target_bbox)])
        res = source.resolve_views(wanted)
        for T in res.T_world_cam[np.asarray(res.reachable, bool)]:
            extra.append(source.observe(T))
    collected = ListSink()
    sinks: list[Sink] = [collected]
    recorders = None
    if record_dir is not None:
        from acevis.record.sinks import make_sinks

        recorders = make_sinks(record_dir)
        sinks.append(recorders)
    try:
        result = run_episode(source, policy, seed, MultiSink(sinks), loop_config or LoopConfig(),
                             run_config=run_config, provenance=provenance())
    finally:
        if recorders is not None:
            recorders.close()
    setup = result.start.setup
    episode_obs = [s.observation for s in result.steps] if views in ("episode", "both") else []
    obs = episode_obs + extra
    robot = getattr(getattr(source, "world", None), "robot", None)
    end = result.end
    executed = end.executed_grasp is not None and end.outcome.value in ("success", "failure")
    path = write_bag(
        out, obs, encoding=encoding, T_world_base=setup.T_world_base,
        T_hand_camera=getattr(robot, "T_hand_cam", None), target_bbox=setup.target_bbox,
        outcome=end.outcome if (outcome and executed) else None,
        outcome_info={"policy": policy.name, "seed": seed, "n_views": end.n_views,
                      "best_quality": float(end.info.get("best_quality", 0.0))},
        metadata={"policy": policy.name, "seed": str(seed), "episode_id": result.start.episode_id,
                  "source": getattr(source, "name", "?"), "views": views,
                  "episode_frames": str(len(episode_obs)), "git_commit": str(provenance().get("git_commit", ""))},
    )
    dirs = [Path(record_dir)] if record_dir is not None else []
    return ExportResult(path, len(obs), len(result.steps), end.outcome.value, dirs)


def main(args: argparse.Namespace) -> int:
    from acevis.config import config_from_args, config_to_dict
    from acevis.core.loop import LoopConfig
    from acevis.core.policies import UnknownPolicyError, make_policy, parse_policy_args
    from acevis.sim import SimSource
    from acevis.sim.config import SimConfig

    t0 = time.perf_counter()
    try:
        policy = make_policy(args.policy, **parse_policy_args(args.policy, args.policy_arg))
    except (UnknownPolicyError, ValueError) as e:
        print(f"acevis export-bag: {e}", file=sys.stderr)
        return 2
    loop_cfg = config_from_args(LoopConfig, args)
    sim_cfg = config_from_args(SimConfig, args, prefix="sim-")
    run_config = {"command": "export-bag", "policy": args.policy, "seed": args.seed, "views": args.views,
                  "loop": config_to_dict(loop_cfg), "sim": config_to_dict(sim_cfg)}
    with SimSource(sim_cfg) as source:
        res = export_session(source, policy, args.seed, args.out, views=args.views, encoding=args.encoding,
                             loop_config=loop_cfg, record_dir=args.record, outcome=not args.no_outcome,
                             run_config=run_config)
    size = res.path.stat().st_size / 1e6
    extra = f" | episode recordings in {res.episode_dirs[0]}" if res.episode_dirs else ""
    print(f"{res.path} | {res.n_frames} depth frames ({args.encoding}), {res.n_episode_views} from the episode | "
          f"outcome {res.outcome} | {size:.1f} MB | {time.perf_counter() - t0:.1f} s{extra}")
    return 0
