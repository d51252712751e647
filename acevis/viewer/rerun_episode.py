"""Re-running one episode of an evaluation with logging, so an episode ``--log none|failures`` did
not record can be replayed: the evaluation's own worker (:class:`acevis.eval.worker.EpisodeWorker`,
the code ``acevis eval`` runs), configured from the folder's ``config.json``, runs that (policy,
seed) once more with ``log="all"`` and writes ``episodes/<policy>-seed<k>/episode.mcap`` where the
evaluation would have. Runs are seeded, so the re-run is the same episode when the code, the
checkpoint and the machine's libraries are the same; :class:`RerunResult` says whether its
outcome and views match the row in ``episodes.csv``.

Nothing in the folder chooses code to run: a ``MODULE:FACTORY`` source named in its config.json
(which anyone who sent you the folder could have written) is imported only when the user passed
the same source on their own command line (``acevis view FOLDER --source MODULE:FACTORY``, given
here as ``trusted_source``); otherwise the re-run is refused with a line saying so.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from acevis.viewer.evaluation import EvalFolder, EvalRow


class RerunError(RuntimeError):
    """The episode cannot be re-run here (no config.json, an unknown policy or source)."""


@dataclass
class RerunResult:
    """The recording written, the worker's new row and whether it agrees with the recorded one."""

    recording: Path
    row: dict[str, Any]
    same_outcome: bool
    same_views: bool

    def describe(self, old: EvalRow) -> str:
        new = f"{self.row.get('outcome')}, {self.row.get('n_views')} views"
        if self.same_outcome and self.same_views:
            return f"re-run reproduced the evaluation's episode ({new})"
        return (f"re-run gave {new}; the evaluation recorded {old.outcome}, {old.n_views} views: not the same "
                "episode (another commit, checkpoint or library version?)")


def worker_spec(folder: EvalFolder, policy: str, source_factory: Any = None, policy_factory: Any = None,
                trusted_source: str | None = None) -> Any:
    """The :class:`~acevis.eval.worker.WorkerSpec` of ``folder``'s evaluation for ``policy``, logging
    every episode as MCAP into the folder (``source_factory``/``policy_factory``: as
    :func:`acevis.eval.runner.evaluate` takes them; default: from config.json, a ``MODULE:FACTORY``
    source only when it equals ``trusted_source``, see module docstring). Built by
    :func:`acevis.eval.runner.make_worker_spec`, as the evaluation's own workers are."""
    from acevis.core.loop import LoopConfig
    from acevis.core.policies import UnknownPolicyError, get_spec
    from acevis.eval.runner import make_worker_spec
    from acevis.eval.spec import EvalConfig
    from acevis.eval.worker import default_policy_factory
    from acevis.viewer.replay import ReplayUnavailable, config_from_record

    ident = folder.config.get("identity")
    if not isinstance(ident, dict):
        raise RerunError(f"{folder.path}: config.json has no 'identity' (needed to re-run an episode)")
    pol = ident.get("policies", {}).get(policy)
    if pol is None:
        raise RerunError(f"{folder.path}: config.json does not describe policy {policy!r}")
    try:
        cfg, _ = config_from_record(get_spec(policy).config_cls, pol.get("config") or {})
        loop, _ = config_from_record(LoopConfig, ident.get("loop") or {})
    except (UnknownPolicyError, ReplayUnavailable) as e:
        raise RerunError(f"{policy}: {e}") from e
    source, source_config = str(ident.get("source", "sim")), ident.get("source_config")
    if source_factory is None:
        source_factory = _source_factory(source, source_config, trusted_source)
    run = EvalConfig(policies=[policy], loop=loop, source=source, source_config=source_config,
                     policy_configs={policy: cfg}, log="all", log_format="mcap")
    return make_worker_spec(run, folder.path, source_factory, policy_factory or default_policy_factory,
                            command="view: re-run of an eval episode")


def _source_factory(source: str, source_config: dict[str, Any] | None, trusted_source: str | None = None) -> Any:
    """The evaluation's source, rebuilt from its recorded spec through the source registry (a
    recorded SimConfig is read leniently: fields added or removed since are noted, not refused).
    A ``MODULE:FACTORY`` spec is refused before anything is imported unless it is ``trusted_source``."""
    from acevis.eval.runner import EVAL_SOURCE_KINDS
    from acevis.sources import FACTORY_KIND, SourceSpecError, parse_source, source_kind

    trusted = trusted_source is not None and source.strip() == trusted_source.strip()
    if source_kind(source) == FACTORY_KIND and not trusted:
        raise RerunError(f"the evaluation's config.json names the source {source!r}, code to import; a folder never "
                         f"chooses code to run: if you trust it, start the viewer with `--source {source}`")
    kinds = EVAL_SOURCE_KINDS if trusted else tuple(k for k in EVAL_SOURCE_KINDS if k != FACTORY_KIND)
    try:
        spec = parse_source(source, kinds)
    except SourceSpecError as e:
        raise RerunError(f"the evaluation's source {source!r} cannot be rebuilt here: {e}") from e
    if spec.kind != "sim":
        return spec.factory()
    from acevis.sim.config import SimConfig
    from acevis.viewer.replay import config_from_record

    return spec.factory(config_from_record(SimConfig, source_config or {})[0])


def rerun(folder: EvalFolder, row: EvalRow, source_factory: Any = None, policy_factory: Any = None,
          trusted_source: str | None = None) -> RerunResult:
    """Run ``row``'s (policy, seed) again with logging (see module docstring); the row's
    ``recording`` then points at the new ``episode.mcap``."""
    from acevis.eval.worker import EpisodeTask

    spec = worker_spec(folder, row.policy, source_factory, policy_factory, trusted_source)
    worker = spec.make_worker()
    try:
        new = worker.run(EpisodeTask(row.policy, row.seed, row.episode))
    finally:
        worker.close()
    if new.get("outcome") == "error":
        raise RerunError(f"the re-run of {row.policy} seed {row.seed} failed: {new.get('error')}")
    folder.refresh_recording(row)
    if row.recording is None:
        raise RerunError(f"the re-run wrote no recording under {folder.path / 'episodes' / row.folder_name}")
    return RerunResult(row.recording, new, new.get("outcome") == row.outcome,
                       int(new.get("n_views", -1)) == row.n_views)
