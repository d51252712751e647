"""Registry of episode sources: where ``acevis run``, ``eval``, ``export-bag`` and the web app get
their episodes from, named by one spec string parsed once.

==================  ===========================================================================
spec                source
==================  ===========================================================================
``sim``             the SAPIEN Panda scene (:class:`acevis.sim.SimSource`; options: ``SimConfig``)
``bag:PATH``        a recorded ROS 2 bag, MCAP or sqlite3 (:class:`acevis.bag.BagSource`;
                    options: :class:`BagOptions`)
``MODULE:FACTORY``  any importable zero-argument callable returning a
                    :class:`~acevis.core.protocols.Source` (it must import in the workers too)
==================  ===========================================================================

Usage::

    spec = parse_source("bag:recordings/session.mcap")   # SourceSpecError names the choices
    factory = spec.factory(BagOptions(allow_truncated=True))  # picklable, zero-argument
    source = factory()                                    # the Source (close() it)

This module sits above core, sim, record and bag (``tests/test_layers.py``): core never imports it,
and the SAPIEN and bag layers are imported only when a factory is called. A new kind is one
:func:`register_source_kind` call with a function ``(spec, options) -> factory``.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from acevis.config import ConfigError

if TYPE_CHECKING:
    from acevis.bag.writer import BagTopics
    from acevis.core.geometry import Bbox
    from acevis.sim.config import SimConfig

SourceFactory = Callable[[], Any]
"""A picklable zero-argument callable returning a :class:`acevis.core.protocols.Source`."""


class SourceSpecError(ConfigError):
    """A source spec that names no source (unknown kind, missing bag, factory that does not import)."""


@dataclass(frozen=True)
class SourceSpec:
    """A parsed source spec: ``kind`` (a registered kind's name), ``arg`` (what follows ``kind:``:
    the bag path, or ``MODULE:FACTORY`` for the factory kind; "" for ``sim``) and the ``text`` it
    was parsed from (what run/eval record as ``source``)."""

    kind: str
    arg: str
    text: str

    def factory(self, options: Any = None) -> SourceFactory:
        """The picklable zero-argument factory of this source; ``options``: the kind's options
        (``SimConfig`` for sim, :class:`BagOptions` for bag, unused for factories; None: defaults)."""
        return SOURCE_KINDS[self.kind].make_factory(self, options)

    def __str__(self) -> str:
        return self.text


@dataclass(frozen=True)
class SourceKind:
    """A registered kind of source: ``syntax`` as shown in help (``bag:PATH``), a one-line
    ``summary``, and ``make_factory(spec, options) -> SourceFactory``; ``check(spec)`` raises
    :class:`SourceSpecError` at parse time for specs that cannot work (a missing file)."""

    name: str
    syntax: str
    summary: str
    make_factory: Callable[[SourceSpec, Any], SourceFactory]
    check: Callable[[SourceSpec], None] | None = None


SOURCE_KINDS: dict[str, SourceKind] = {}
FACTORY_KIND = "factory"
"""The kind of ``MODULE:FACTORY`` specs (matched last: any other ``NAME:`` prefix wins)."""


def register_source_kind(name: str, syntax: str, summary: str,
                         check: Callable[[SourceSpec], None] | None = None,
                         ) -> Callable[[Callable[[SourceSpec, Any], SourceFactory]], Callable[[SourceSpec, Any], SourceFactory]]:
    """Decorator: register ``make_factory(spec, options) -> SourceFactory`` as the source kind
    ``name``. ``syntax`` is ``name`` (no argument) or ``name:ARG`` (the spec ``name:...``)."""

    def deco(make: Callable[[SourceSpec, Any], SourceFactory]) -> Callable[[SourceSpec, Any], SourceFactory]:
        if name in SOURCE_KINDS and SOURCE_KINDS[name].make_factory is not make:
            raise ValueError(f"source kind {name!r} registered twice")
        SOURCE_KINDS[name] = SourceKind(name, syntax, summary, make, check)
        return make

    return deco


def describe_sources(kinds: Sequence[str] | None = None) -> str:
    """``sim (the SAPIEN Panda scene), bag:PATH (...), MODULE:FACTORY (...)`` for help and errors."""
    names = list(SOURCE_KINDS) if kinds is None else list(kinds)
    return ", ".join(f"{SOURCE_KINDS[n].syntax} ({SOURCE_KINDS[n].summary})" for n in names)


def source_kind(text: str) -> str | None:
    """The registered kind a spec names (``sim``, ``bag``, ``factory`` ...), None for none;
    nothing is imported or checked (see :func:`parse_source` for that)."""
    t = text.strip()
    for kind in SOURCE_KINDS.values():
        if kind.name == FACTORY_KIND:
            continue
        if ":" in kind.syntax and t.startswith(kind.name + ":"):
            return kind.name
        if ":" not in kind.syntax and t == kind.name:
            return kind.name
    if ":" in t and not t.startswith(":") and not t.endswith(":"):
        return FACTORY_KIND
    return None


def parse_source(text: str, kinds: Sequence[str] | None = None) -> SourceSpec:
    """Parse a source spec once (``sim``, ``bag:PATH``, ``MODULE:FACTORY``), restricted to
    ``kinds`` (None: every registered kind). Raises :class:`SourceSpecError` (one line naming the
    choices) for an unknown or unusable spec; a factory is imported here (only when ``kinds``
    admits it: a spec read from a file is parsed without the factory kind), a bag path checked."""
    allowed = list(SOURCE_KINDS) if kinds is None else list(kinds)
    t = text.strip()
    kind = source_kind(t)
    if kind is None:
        raise SourceSpecError(f"unknown source {text!r}; the sources are: {describe_sources(allowed)}")
    if kind not in allowed:
        raise SourceSpecError(f"{text!r} ({SOURCE_KINDS[kind].syntax}) cannot be used here; "
                              f"the sources are: {describe_sources(allowed)}")
    syntax = SOURCE_KINDS[kind].syntax
    arg = t if kind == FACTORY_KIND else (t[len(kind) + 1:] if ":" in syntax else "")
    spec = SourceSpec(kind, arg, t)
    check = SOURCE_KINDS[kind].check
    if check is not None:
        check(spec)
    return spec


# --- sim -------------------------------------------------------------------------------------


@dataclass
class SimSourceFactory:
    """Builds the SAPIEN source from a :class:`acevis.sim.config.SimConfig` (None: defaults); picklable."""

    config: SimConfig | None = None

    def __call__(self) -> Any:
        from acevis.sim import SimSource
        from acevis.sim.config import SimConfig

        return SimSource(self.config if self.config is not None else SimConfig())


@register_source_kind("sim", "sim", "the SAPIEN Panda scene")
def _sim_factory(spec: SourceSpec, options: Any) -> SourceFactory:
    return SimSourceFactory(options)


# --- bag -------------------------------------------------------------------------------------


@dataclass(frozen=True)
class BagOptions:
    """How a recorded session is read (the ``bag:PATH`` kind's options)."""

    target_bbox: Bbox | None = None
    """The target in the bag's base frame; None: the bbox stored in the bag's acevis metadata."""
    topics: BagTopics | None = None
    """Topic and frame names (None: :class:`acevis.bag.writer.BagTopics` defaults)."""
    tf_tolerance_s: float | None = None
    """How far (s) from a /tf sample a depth frame's pose may be taken (None: BagSource's default)."""
    allow_truncated: bool = False
    """Use the frames before the damage of a truncated or corrupt bag instead of refusing it."""


@dataclass
class BagSourceFactory:
    """Builds a :class:`acevis.bag.source.BagSource` on ``path`` (picklable)."""

    path: str
    options: BagOptions = field(default_factory=BagOptions)

    def __call__(self) -> Any:
        from acevis.bag.source import BagSource

        o = self.options
        extra: dict[str, Any] = {} if o.tf_tolerance_s is None else {"tf_tolerance_s": float(o.tf_tolerance_s)}
        return BagSource(Path(self.path), o.target_bbox, o.topics, allow_truncated=o.allow_truncated, **extra)


def _check_bag(spec: SourceSpec) -> None:
    if not spec.arg:
        raise SourceSpecError(f"{spec.text!r}: give the bag after 'bag:' (a .mcap file or a rosbag2 folder)")
    if not Path(spec.arg).exists():
        raise SourceSpecError(f"bag file not found: {spec.arg}")


@register_source_kind("bag", "bag:PATH", "a recorded ROS 2 bag: MCAP or sqlite3", check=_check_bag)
def _bag_factory(spec: SourceSpec, options: Any) -> SourceFactory:
    return BagSourceFactory(spec.arg, options if options is not None else BagOptions())


# --- MODULE:FACTORY ----------------------------------------------------------------------------


@dataclass
class ImportedSourceFactory:
    """Imports ``MODULE:ATTR`` where it is called (each worker) and calls it; picklable by name."""

    target: str

    def __call__(self) -> Any:
        return import_callable(self.target)()


def import_callable(target: str) -> Callable[[], Any]:
    """``MODULE:ATTR`` -> the callable; :class:`SourceSpecError` when it does not import or is not callable."""
    mod, _, attr = target.partition(":")
    try:
        obj = getattr(importlib.import_module(mod), attr)
    except (ImportError, AttributeError) as e:
        raise SourceSpecError(f"cannot import {target!r} ({e})") from e
    if not callable(obj):
        raise SourceSpecError(f"{target!r} is not a callable (a Source factory)")
    return obj  # type: ignore[no-any-return]


def _check_factory(spec: SourceSpec) -> None:
    import_callable(spec.arg)


@register_source_kind(FACTORY_KIND, "MODULE:FACTORY", "an importable zero-argument callable returning a Source",
                      check=_check_factory)
def _imported_factory(spec: SourceSpec, options: Any) -> SourceFactory:
    return ImportedSourceFactory(spec.arg)


__all__ = [
    "SOURCE_KINDS", "BagOptions", "BagSourceFactory", "ImportedSourceFactory", "SimSourceFactory", "SourceFactory",
    "SourceKind", "SourceSpec", "SourceSpecError", "describe_sources", "import_callable", "parse_source",
    "register_source_kind", "source_kind",
]
