"""Headless batch evaluation of NBV policies: seeded episodes, resumable CSV, Table-1 metrics.

Public API::

    from acevis.eval import EvalConfig, evaluate, write_report

    cfg = EvalConfig(policies=["top-view", "breyer-ig"], episodes=100, workers=2)
    res = evaluate(cfg, "out/eval")          # DIR/episodes.csv, config.json, table.md/csv, *.png
    write_report("out/eval")                 # recompute table and plots from episodes.csv

Modules: :mod:`~acevis.eval.spec` (EvalConfig, identity), :mod:`~acevis.eval.worker` (one
episode on a worker-local source), :mod:`~acevis.executors` (inline / processes / Ray; shared with datagen),
:mod:`~acevis.eval.store` (episodes.csv), :mod:`~acevis.eval.metrics` (SR/FR/AR, k-views SR,
intervals), :mod:`~acevis.eval.report` (table.md, table.csv, plots), :mod:`~acevis.eval.runner`
(:func:`evaluate`).
"""

from acevis.eval.metrics import Interval, PolicySummary, mean_t, summarize, wilson
from acevis.eval.report import Report, write_report
from acevis.eval.runner import EvalResult, ResumeMismatchError, evaluate, resolve_policy_configs
from acevis.eval.spec import DEFAULT_SEED_BASE, EvalConfig
from acevis.eval.worker import EpisodeTask, EpisodeWorker, WorkerSpec

__all__ = [
    "DEFAULT_SEED_BASE",
    "EpisodeTask",
    "EpisodeWorker",
    "EvalConfig",
    "EvalResult",
    "Interval",
    "PolicySummary",
    "Report",
    "ResumeMismatchError",
    "WorkerSpec",
    "evaluate",
    "mean_t",
    "resolve_policy_configs",
    "summarize",
    "wilson",
    "write_report",
]
