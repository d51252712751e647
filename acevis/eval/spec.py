"""What an evaluation is: policies x seeded episodes under one loop/simulation configuration.

:class:`EvalConfig` is the resolved configuration (saved as ``DIR/config.json``). Its
*identity* (:meth:`EvalConfig.identity`) is everything that determines an episode's result --
the loop config, the source config, the seed base and each policy's config and checkpoint --
and nothing that only changes how fast it runs (workers, Ray, logging). A rerun into the same
folder continues only when the identities agree (policies may be added and episodes extended).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass, field
from typing import Any, Literal

from acevis.core.loop import LoopConfig

LogMode = Literal["none", "failures", "all"]
LogFormat = Literal["both", "mcap", "rrd"]

DEFAULT_SEED_BASE = 1_000_000
"""Evaluation seeds start here, clear of the seeds training scenes are generated from
(``acevis datagen`` uses seed .. seed + scenes - 1; the shipped data: 100000 .. 102999)."""


@dataclass
class EvalConfig:
    """A batch evaluation (``acevis eval``)."""

    policies: list[str]
    """Policy names (the registry's), evaluated on the same seeded scenes."""
    episodes: int = 100
    """Episodes per policy; episode i uses seed ``seed_base + i``."""
    seed_base: int = DEFAULT_SEED_BASE
    """Seed of episode 0."""
    workers: int = 2
    """Worker processes (each keeps one source for many episodes); 0 = run in this process."""
    ray: str | None = None
    """Ray cluster address ('auto', 'ray://host:port', 'host:port' or 'local'); None = local processes."""
    log: LogMode = "none"
    """Which episodes to record as .rrd/.mcap under DIR/episodes/<policy>-seed<k>/."""
    log_format: LogFormat = "mcap"
    """What a recorded episode is written as: 'mcap' (the viewer replays it alone and Rerun opens
    it; about 5 % more worker CPU per episode), 'both' (.mcap and .rrd: about 40 % more on cheap
    model-free episodes) or 'rrd'."""
    loop: LoopConfig = field(default_factory=LoopConfig)
    """The closed loop's stopping rule and budget."""
    source: str = "sim"
    """Where episodes run: 'sim' (SAPIEN) or a custom factory's name (tests)."""
    source_config: dict[str, Any] | None = None
    """The source's resolved config (SimConfig as a dict), part of the identity."""
    policy_configs: dict[str, Any] = field(default_factory=dict)
    """Policy name -> its config dataclass instance (defaults plus --policy-arg)."""
    checkpoints: dict[str, str] = field(default_factory=dict)
    """Policy name -> checkpoint hash of its model ('' for model-free policies)."""
    retry_errors: bool = False
    """Rerun episodes recorded with outcome 'error' (otherwise they count as done)."""
    torch_threads: int = 1
    """Torch intra-op threads per worker process (1: on a shared CPU more threads per worker are
    several times slower for these small tensors; workers give the parallelism)."""

    def __post_init__(self) -> None:
        if not self.policies:
            raise ValueError("EvalConfig.policies: give at least one policy")
        dup = sorted({p for p in self.policies if self.policies.count(p) > 1})
        if dup:
            raise ValueError(f"EvalConfig.policies: listed twice: {dup}")
        if int(self.episodes) < 1:
            raise ValueError(f"EvalConfig.episodes must be >= 1, got {self.episodes}")
        if int(self.workers) < 0:
            raise ValueError(f"EvalConfig.workers must be >= 0, got {self.workers}")
        if int(self.torch_threads) < 1:
            raise ValueError(f"EvalConfig.torch_threads must be >= 1, got {self.torch_threads}")
        if self.log_format not in ("both", "mcap", "rrd"):
            raise ValueError(f"EvalConfig.log_format must be both, mcap or rrd, got {self.log_format!r}")
        if self.log not in ("none", "failures", "all"):
            raise ValueError(f"EvalConfig.log must be none, failures or all, got {self.log!r}")

    @property
    def seeds(self) -> list[int]:
        return [self.seed_base + i for i in range(self.episodes)]

    def policy_identity(self, name: str) -> dict[str, Any]:
        """What determines an episode of policy ``name`` (JSON-able)."""
        from acevis.config import config_to_dict

        cfg = self.policy_configs.get(name)
        return _jsonable({
            "policy": name,
            "policy_config": without_added_defaults("policy_config", config_to_dict(cfg)) if cfg is not None else None,
            "checkpoint_hash": self.checkpoints.get(name, ""),
            "loop": without_added_defaults("loop", config_to_dict(self.loop)),
            "source": self.source,
            "source_config": without_added_defaults("source_config", self.source_config),
        })

    def config_hash(self, name: str) -> str:
        """Short hash of :meth:`policy_identity` (the ``config_hash`` column)."""
        blob = json.dumps(self.policy_identity(name), sort_keys=True).encode()
        return hashlib.sha256(blob).hexdigest()[:16]

    def identity(self) -> dict[str, Any]:
        from acevis.config import config_to_dict

        return _jsonable({
            "loop": without_added_defaults("loop", config_to_dict(self.loop)),
            "source": self.source,
            "source_config": without_added_defaults("source_config", self.source_config),
            "seed_base": self.seed_base,
            "policies": {
                p: {
                    "config": without_added_defaults("policy_config", config_to_dict(self.policy_configs[p]))
                    if p in self.policy_configs else None,
                    "checkpoint_hash": self.checkpoints.get(p, ""),
                    "config_hash": self.config_hash(p),
                }
                for p in self.policies
            },
        })

    def to_dict(self) -> dict[str, Any]:
        """The resolved config as saved in config.json."""
        return {
            "policies": list(self.policies),
            "episodes": self.episodes,
            "seed_base": self.seed_base,
            "workers": self.workers,
            "ray": self.ray,
            "log": self.log,
            "log_format": self.log_format,
            "torch_threads": self.torch_threads,
            "t_max": self.loop.t_max,
            "identity": self.identity(),
        }


def _jsonable(d: Any) -> Any:
    """Round-trip through JSON so tuples/lists and numpy scalars compare equal."""
    return json.loads(json.dumps(d, default=_default))


def _default(o: Any) -> Any:
    if hasattr(o, "tolist"):
        return o.tolist()
    if dataclasses.is_dataclass(o):
        from acevis.config import config_to_dict

        return config_to_dict(o)
    return str(o)


ADDED_AT_DEFAULT: dict[str, dict[str, Any]] = {
    "loop": {"reachable_only": False},
    "source_config": {"scenes": "packed"},
    "policy_config": {"detector_checkpoint": "", "render_depth": True, "detector_quality": "calibrated"},
}
"""Fields added to the identity's configs after evaluations were published, with the value every
run before them had: left out of the identity and the ``config_hash`` while they hold it, so a
folder written before they existed still resumes (and its hashes still match)."""


def without_added_defaults(section: str, values: dict[str, Any] | None) -> dict[str, Any] | None:
    """``values`` of identity section ``section`` without the fields of :data:`ADDED_AT_DEFAULT`
    that hold their old value."""
    if values is None:
        return None
    old = ADDED_AT_DEFAULT.get(section, {})
    return {k: v for k, v in values.items() if not (k in old and v == old[k])}


def identity_differences(old: dict[str, Any], new: dict[str, Any]) -> list[str]:
    """Human-readable differences that forbid resuming (policies only in ``new`` are fine)."""
    diffs: list[str] = []

    def walk(a: Any, b: Any, path: str) -> None:
        if isinstance(a, dict) and isinstance(b, dict):
            for k in sorted(set(a) | set(b)):
                if k not in a or k not in b:
                    diffs.append(f"{path}{k}: {a.get(k, '<absent>')!r} (existing) vs {b.get(k, '<absent>')!r} (now)")
                else:
                    walk(a[k], b[k], f"{path}{k}.")
        elif a != b:
            diffs.append(f"{path.rstrip('.')}: {a!r} (existing) vs {b!r} (now)")

    for key in ("loop", "source", "source_config", "seed_base"):
        walk({key: old.get(key)}, {key: new.get(key)}, "")
    old_p, new_p = old.get("policies", {}), new.get("policies", {})
    for p in sorted(set(old_p) & set(new_p)):
        walk({k: v for k, v in old_p[p].items() if k != "config_hash"},
             {k: v for k, v in new_p[p].items() if k != "config_hash"}, f"policies.{p}.")
    return diffs
