"""A closed-loop episode written as a ROS 2 bag, as if recorded on the real robot (``acevis export-bag``).

:func:`export_session` runs one episode of a policy on any :class:`~acevis.core.protocols.Source`
and hands its depth views (and, on request, every reachable candidate view of the freshly reset
scene) to :func:`acevis.bag.writer.write_bag`; :class:`acevis.bag.source.BagSource` reads
the bag back (``acevis run --source bag:PATH``). The bag's ``/tf_static`` hand -> camera mount is
the source's own when it has a wrist camera on an arm (:func:`hand_camera_mount`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from acevis.core.loop import LoopConfig
from acevis.core.protocols import Source

ExportViews = Literal["episode", "candidates", "both"]
"""Which views go into the bag: the episode's, the candidates' (initial view + every reachable
candidate view around the target, Breyer et al.'s sphere, seen before the episode), or both
(the episode's, then the candidates')."""
EXPORT_VIEWS: tuple[str, ...] = ("episode", "candidates", "both")


@dataclass
class ExportResult:
    """What :func:`export_session` wrote: the bag's ``path`` (the .mcap), ``n_frames`` depth frames
    of which ``n_episode_views`` from the episode, the episode's ``outcome`` and the folders that
    hold its own .rrd/.mcap recordings (``episode_dirs``, empty without ``record_dir``)."""

    path: Path
    n_frames: int
    n_episode_views: int
    outcome: str
    episode_dirs: list[Path]


def hand_camera_mount(source: Source) -> NDArray[np.float64] | None:
    """``T_hand_cam`` (4, 4): the wrist camera's mount on the hand when ``source`` has an arm and
    says where its camera sits (``SimSource.T_hand_cam``), else None (the bag then takes
    :data:`acevis.bag.writer.T_HAND_CAMERA_DEFAULT`)."""
    mount = getattr(source, "T_hand_cam", None)
    return None if mount is None else np.asarray(mount, dtype=np.float64)


def candidate_observations(source: Source, seed: int) -> list[Any]:
    """Reset ``source`` to ``seed`` and observe the initial view and every reachable candidate view
    around the target (:func:`acevis.core.views.breyer_candidate_views`), in that order."""
    from acevis.core.views import breyer_candidate_views

    setup = source.reset(seed)
    wanted = np.concatenate([setup.T_world_cam0[None], breyer_candidate_views(setup.target_bbox)])
    res = source.resolve_views(wanted)
    return [source.observe(T) for T in res.T_world_cam[np.asarray(res.reachable, bool)]]


def export_session(
    source: Source,
    policy: Any,
    seed: int,
    out: str | Path,
    *,
    views: ExportViews = "both",
    encoding: str = "16UC1",
    loop_config: LoopConfig | None = None,
    record_dir: str | Path | None = None,
    outcome: bool = True,
    run_config: dict[str, Any] | None = None,
) -> ExportResult:
    """Run one episode of ``policy`` on ``source`` (scene ``seed``) and write its views as a ROS 2
    bag at ``out`` (a ``.mcap`` file, or a rosbag2 folder); ``views``: see :data:`ExportViews`;
    ``encoding``: depth as 16UC1 millimetres or 32FC1 metres; ``record_dir``: also write the
    episode's episode.rrd/.mcap there; ``outcome``: store the executed grasp's outcome in the bag.
    Raises ValueError for an unknown ``views``."""
    from acevis.bag.writer import write_bag
    from acevis.core.loop import run_episode
    from acevis.provenance import provenance

    if views not in EXPORT_VIEWS:
        raise ValueError(f"views must be episode, candidates or both, got {views!r}")
    extra = candidate_observations(source, seed) if views in ("candidates", "both") else []
    prov = provenance()
    recorders = None
    if record_dir is not None:
        from acevis.record.sinks import make_sinks

        recorders = make_sinks(record_dir)
    try:
        result = run_episode(source, policy, seed, recorders, loop_config or LoopConfig(),
                             run_config=run_config, provenance=prov)
    finally:
        if recorders is not None:
            recorders.close()
    setup, end = result.start.setup, result.end
    episode_obs = [s.observation for s in result.steps] if views in ("episode", "both") else []
    obs = episode_obs + extra
    executed = end.executed_grasp is not None and end.outcome.value in ("success", "failure")
    path = write_bag(
        out, obs, encoding=encoding, T_world_base=setup.T_world_base,
        T_hand_camera=hand_camera_mount(source), target_bbox=setup.target_bbox,
        outcome=end.outcome if (outcome and executed) else None,
        outcome_info={"policy": policy.name, "seed": seed, "n_views": end.n_views,
                      "best_quality": float(end.info.get("best_quality", 0.0))},
        metadata={"policy": policy.name, "seed": str(seed), "episode_id": result.start.episode_id,
                  "source": source.name, "views": views,
                  "episode_frames": str(len(episode_obs)), "git_commit": str(prov.get("git_commit", ""))},
    )
    dirs = [Path(record_dir)] if record_dir is not None else []
    return ExportResult(path, len(obs), len(result.steps), end.outcome.value, dirs)


__all__ = ["EXPORT_VIEWS", "ExportResult", "ExportViews", "candidate_observations", "export_session",
           "hand_camera_mount"]
