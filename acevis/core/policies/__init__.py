"""Registry of next-best-view policies.

A policy is registered with :func:`register_policy` next to a typed config dataclass (one
docstring per field: they become ``acevis run`` options and ``acevis policies`` help). Copy
``template.py`` to add one. Built-ins are imported lazily on first use.
"""

from __future__ import annotations

import dataclasses
import difflib
import importlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

_BUILTIN_MODULES = (
    "acevis.core.policies.baselines",
    "acevis.core.policies.breyer",
    "acevis.core.policies.learned",
)


@dataclass(frozen=True)
class PolicySpec:
    name: str
    factory: Callable[..., Any]
    config_cls: type
    summary: str


_REGISTRY: dict[str, PolicySpec] = {}
_loaded = False


class UnknownPolicyError(KeyError):
    def __str__(self) -> str:  # KeyError quotes its message otherwise
        return str(self.args[0])


def register_policy(name: str, config_cls: type, summary: str) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """Decorator: register ``factory(config) -> Policy`` under ``name``."""

    def deco(factory: Callable[..., Any]) -> Callable[..., Any]:
        if name in _REGISTRY and _REGISTRY[name].factory is not factory:
            raise ValueError(f"policy {name!r} registered twice")
        _REGISTRY[name] = PolicySpec(name, factory, config_cls, summary)
        return factory

    return deco


def _load_builtins() -> None:
    global _loaded
    if _loaded:
        return
    _loaded = True
    for mod in _BUILTIN_MODULES:
        try:
            importlib.import_module(mod)
        except ModuleNotFoundError as e:
            if e.name != mod:
                raise


def policy_specs() -> dict[str, PolicySpec]:
    _load_builtins()
    return dict(_REGISTRY)


def policy_names() -> list[str]:
    return list(policy_specs())


def get_spec(name: str) -> PolicySpec:
    specs = policy_specs()
    if name not in specs:
        close = difflib.get_close_matches(name, specs, n=3)
        hint = f" Did you mean {' or '.join(close)}?" if close else ""
        raise UnknownPolicyError(f"unknown policy {name!r}.{hint} Available: {', '.join(specs)}")
    return specs[name]


def make_policy(name: str, config: Any | None = None, **overrides: Any) -> Any:
    """Build a registered policy from its config (default config, with ``overrides`` applied)."""
    spec = get_spec(name)
    cfg = config if config is not None else spec.config_cls()
    if overrides:
        names = {f.name for f in dataclasses.fields(cfg)}
        bad = sorted(set(overrides) - names)
        if bad:
            raise ValueError(f"policy {name!r} has no parameter(s) {bad}; it has {sorted(names)}")
        cfg = dataclasses.replace(cfg, **overrides)
    return spec.factory(cfg)


def parse_policy_args(name: str, pairs: list[str]) -> dict[str, Any]:
    """``KEY=VALUE`` strings typed by policy ``name``'s config fields (what ``--policy-arg`` gives):
    :func:`acevis.config.parse_assignments`. Raises UnknownPolicyError, or ConfigError naming the
    policy, the parameter and the value."""
    from acevis.config import parse_assignments

    return parse_assignments(get_spec(name).config_cls, pairs, owner=f"policy {name!r}")
