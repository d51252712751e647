"""Typed dataclass configs on the command line.

A config is a dataclass whose fields carry a docstring-like ``help`` in their metadata
(``field(default=..., metadata={"help": "..."})``) or a plain string literal right under them
(picked up from the source). :func:`add_config_arguments` turns the fields into ``--prefix-name``
options and :func:`config_from_args` builds the dataclass back; :func:`parse_assignments` reads
``KEY=VALUE`` strings (``--policy-arg``) against the same fields. Both convert text with the one
parser of typed values, :func:`parse_value`.

It also holds :class:`ConfigError` and the value checks (:func:`check_range`, :func:`check_ranges`,
:func:`check_device`) that every layer uses, so it imports nothing from acevis: it is the
dependency-free base of the layers (``tests/test_layers.py``); parsers of option values that need
a layer above it live with their users (``acevis.commands.options.parse_bbox``).
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import math
import textwrap
import types
import typing
from collections.abc import Callable, Sequence
from typing import Any, TypeVar

T = TypeVar("T")


class ConfigError(ValueError):
    """A configuration value that cannot work (names the field and the value)."""


def check_range(cls_name: str, field_name: str, value: Any, lo: float | None = None, hi: float | None = None,
                integer: bool = False, lo_open: bool = False) -> None:
    """Raise :class:`ConfigError` unless ``value`` is a finite number (an integer when asked) in
    ``[lo, hi]`` (``(lo, hi]`` with ``lo_open``)."""
    import math

    ok = isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(float(value))
    if ok and integer:
        ok = float(value).is_integer()
    if ok and lo is not None:
        ok = value > lo if lo_open else value >= lo
    if ok and hi is not None:
        ok = value <= hi
    if not ok:
        kind = "an integer" if integer else "a finite number"
        bounds = "".join([f" {'>' if lo_open else '>='} {lo:g}" if lo is not None else "",
                          " and" if lo is not None and hi is not None else "", f" <= {hi:g}" if hi is not None else ""])
        raise ConfigError(f"{cls_name}.{field_name} must be {kind}{bounds}, got {value!r}")


Range = tuple[float | None, float | None, bool]
"""(lo, hi, integer) of a numeric config field (None: unbounded on that side)."""


def check_ranges(obj: Any, ranges: dict[str, Range]) -> None:
    """:func:`check_range` on every field of dataclass ``obj`` named in ``ranges`` (one place for a
    config class's numeric bounds; the first bad field raises :class:`ConfigError`)."""
    name = type(obj).__name__
    for field_name, (lo, hi, integer) in ranges.items():
        check_range(name, field_name, getattr(obj, field_name), lo, hi, integer=integer)


def check_device(text: Any, what: str = "--device") -> str:
    """``text`` if it names a torch device this machine has (``cpu``, ``cuda``, ``cuda:N``); else
    :class:`ConfigError` in one line naming ``what`` and the value."""
    import torch

    if not isinstance(text, str) or not text.strip():
        raise ConfigError(f"{what} must name a torch device (cpu, cuda, cuda:N), got {text!r}")
    try:
        dev = torch.device(text.strip())
    except (RuntimeError, TypeError, ValueError):
        raise ConfigError(f"{what} must name a torch device (cpu, cuda, cuda:N), got {text!r}") from None
    if dev.type == "cuda":
        n = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if n == 0:
            raise ConfigError(f"{what} {text!r}: this machine has no CUDA device (use cpu)")
        if dev.index is not None and dev.index >= n:
            raise ConfigError(f"{what} {text!r}: this machine has {n} CUDA device(s), cuda:0..cuda:{n - 1}")
    elif dev.type != "cpu":
        raise ConfigError(f"{what} {text!r}: acevis runs on cpu or cuda")
    return text


INT_MAX = 2**63 - 1
"""The largest whole number an option takes (seeds are stored as 64-bit integers)."""


def int_at_least(lo: int) -> Any:
    """argparse type: a whole number >= ``lo`` (seeds, counts) and at most :data:`INT_MAX`, with a
    one-line error."""

    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a whole number >= {lo}, got {text!r}") from None
        if v < lo:
            raise argparse.ArgumentTypeError(f"expected a whole number >= {lo}, got {v}")
        if v > INT_MAX:
            raise argparse.ArgumentTypeError(f"expected a whole number <= 2**63 - 1, got {v}")
        return v

    parse.__name__ = f"int>={lo}"
    return parse


def float_in(lo: float, hi: float, lo_open: bool = False, unit: str = "") -> Any:
    """argparse type: a finite number in ``[lo, hi]`` (``(lo, hi]`` with ``lo_open``), with a one-line
    error naming the range (and ``unit``)."""
    left = "(" if lo_open else "["
    where = f"{left}{lo:g}, {hi:g}]{' ' + unit if unit else ''}"

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number in {where}, got {text!r}") from None
        if not math.isfinite(v) or v < lo or v > hi or (lo_open and v == lo):
            raise argparse.ArgumentTypeError(f"expected a number in {where}, got {text}")
        return v

    parse.__name__ = f"number in {where}"
    return parse


non_negative_int = int_at_least(0)
positive_int = int_at_least(1)


def prepare_out_dir(path: str | Any, what: str = "--out") -> Any:
    """Create the output folder ``path`` (a Path is returned); :class:`ConfigError` names the path
    when it is a file or cannot be created."""
    from pathlib import Path

    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ConfigError(f"{what} {p}: exists and is not a folder")
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ConfigError(f"{what} {p}: cannot create the folder ({e.strerror or e})") from e
    probe = p / ".acevis-write-test"
    try:
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as e:
        raise ConfigError(f"{what} {p}: the folder is not writable ({e.strerror or e})") from e
    return p


def prepare_out_file(path: str | Any, what: str = "--out", suffixes: Sequence[str] | None = None) -> Any:
    """Check, before any work, that a file can be written at ``path`` (its folder is created; a Path
    is returned): :class:`ConfigError` names the path when it is a folder, its folder cannot be
    made or written, or its suffix is not one of ``suffixes``."""
    from pathlib import Path

    p = Path(path)
    if suffixes is not None and p.suffix.lower() not in suffixes:
        raise ConfigError(f"{what} {p}: the file type {p.suffix or '(none)'!r} is not one of {', '.join(suffixes)}")
    if p.is_dir():
        raise ConfigError(f"{what} {p}: is a folder, not a file")
    prepare_out_dir(p.parent if str(p.parent) else ".", what=f"{what} {p}: its folder")
    return p


def explicit_dests(parser: argparse.ArgumentParser, argv: Sequence[str]) -> set[str]:
    """The option destinations that ``argv`` sets itself (not left at their defaults): what a
    preset (:mod:`acevis.presets`) must not override."""
    actions = parser._actions  # noqa: SLF001 - argparse has no public listing of actions
    saved = [(a, a.default) for a in actions]
    try:
        for a in actions:
            a.default = argparse.SUPPRESS
        ns, _ = parser.parse_known_args(list(argv))
    except SystemExit:  # the real parse already accepted argv; be safe anyway
        return set()
    finally:
        for a, d in saved:
            a.default = d
    return set(vars(ns))


def field_docs(cls: type) -> dict[str, str]:
    """Docstrings written under dataclass fields (``x: int = 1`` then ``\"\"\"doc\"\"\"``)."""
    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if not dataclasses.is_dataclass(klass):
            continue
        try:
            src = textwrap.dedent(inspect.getsource(klass))
        except (OSError, TypeError):
            continue
        body = ast.parse(src).body[0].body  # type: ignore[attr-defined]
        for a, b in zip(body, body[1:], strict=False):
            if isinstance(a, ast.AnnAssign) and isinstance(a.target, ast.Name):
                if isinstance(b, ast.Expr) and isinstance(b.value, ast.Constant) and isinstance(b.value.value, str):
                    docs[a.target.id] = " ".join(b.value.value.split())
    for f in dataclasses.fields(cls):
        if "help" in f.metadata:
            docs[f.name] = f.metadata["help"]
    return docs


_TRUE = ("1", "true", "yes", "on")
_FALSE = ("0", "false", "no", "off")


def _type_name(typ: Any) -> str:
    return {int: "an integer", float: "a number", str: "a string", bool: "true or false"}.get(
        typ, getattr(typ, "__name__", str(typ)))


def parse_value(typ: Any, text: str) -> Any:
    """``text`` as a value of the config field type ``typ``: bool (1/true/yes/on, 0/false/no/off),
    int, float, str, ``tuple[X, ...]`` (comma-separated, spaces ignored), ``Literal[...]`` (one of
    its choices), ``X | None`` ("none" is None). Raises ValueError saying what was expected."""
    origin, args = typing.get_origin(typ), typing.get_args(typ)
    if typ is bool:
        low = text.strip().lower()
        if low not in _TRUE + _FALSE:
            raise ValueError(f"expected true or false, got {text!r}")
        return low in _TRUE
    if origin is tuple:
        elem = args[0]
        try:
            return tuple(elem(v) for v in text.replace(" ", "").split(",") if v)
        except ValueError:
            raise ValueError(f"expected comma-separated values, each {_type_name(elem)}, got {text!r}") from None
    if origin is typing.Literal:
        if text not in args:
            raise ValueError(f"expected one of {', '.join(map(str, args))}, got {text!r}")
        return text
    if origin in (typing.Union, types.UnionType) and type(None) in args:
        inner = [a for a in args if a is not type(None)]
        if text.strip().lower() == "none":
            return None
        if len(inner) == 1:
            return parse_value(inner[0], text)
    if typ in (int, float, str):
        try:
            return typ(text)
        except ValueError:
            raise ValueError(f"expected {_type_name(typ)}, got {text!r}") from None
    raise ValueError(f"a {getattr(typ, '__name__', typ)} cannot be given as text")


def text_parser(typ: Any) -> Callable[[str], Any]:
    """argparse ``type=`` for a field of type ``typ``: :func:`parse_value`, its error as argparse's one line."""

    def parse(text: str) -> Any:
        try:
            return parse_value(typ, text)
        except ValueError as e:
            raise argparse.ArgumentTypeError(str(e)) from None

    parse.__name__ = getattr(typ, "__name__", "value")
    return parse


def parse_assignments(cls: type, pairs: Sequence[str], owner: str | None = None) -> dict[str, Any]:
    """``KEY=VALUE`` strings -> ``{field: value}`` typed by the dataclass ``cls``'s fields (``-`` in a
    key reads as ``_``; values through :func:`parse_value`). Raises :class:`ConfigError` naming
    ``owner`` (default the class name), the field and the value; the caller adds its flag's name."""
    owner = owner or cls.__name__
    hints = typing.get_type_hints(cls)
    names = sorted(f.name for f in dataclasses.fields(cls))  # type: ignore[arg-type]
    out: dict[str, Any] = {}
    for pair in pairs:
        if "=" not in pair:
            raise ConfigError(f"expected KEY=VALUE, got {pair!r}")
        key, value = pair.split("=", 1)
        key = key.strip().replace("-", "_")
        if key not in names:
            raise ConfigError(f"{owner} has no parameter {key!r}; it has {names}")
        try:
            out[key] = parse_value(hints[key], value)
        except ValueError as e:
            raise ConfigError(f"{owner} parameter {key!r}: {e}") from None
    return out


def add_config_arguments(parser: argparse.ArgumentParser | Any, cls: type, prefix: str = "",
                         title: str | None = None) -> None:
    """Add one ``--{prefix}{field-name}`` option per field of dataclass ``cls``."""
    doc = (cls.__doc__ or "").strip()
    if doc.startswith(cls.__name__ + "("):  # the signature dataclasses put there
        doc = ""
    group = parser.add_argument_group(title or f"{cls.__name__} options", doc.split("\n")[0] or None)
    docs = field_docs(cls)
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if f.name.startswith("_") or f.metadata.get("cli") is False:
            continue
        typ = hints[f.name]
        default = f.default if f.default is not dataclasses.MISSING else (
            f.default_factory() if f.default_factory is not dataclasses.MISSING else None  # type: ignore[misc]
        )
        opt = "--" + prefix + f.name.replace("_", "-")
        help_ = docs.get(f.name, "").replace("%", "%%")  # argparse formats help strings
        dest = prefix.replace("-", "_") + f.name
        origin = typing.get_origin(typ)
        if typ is bool:
            action = group.add_argument(opt, dest=dest, action=argparse.BooleanOptionalAction, default=default,
                                        help=f"{help_} (default: {default})")
        elif origin is tuple:
            action = group.add_argument(opt, dest=dest, default=default, type=text_parser(typ), metavar="A,B,...",
                                        help=f"{help_} (default: {','.join(map(str, default or ()))})")
        elif typ in (int, float, str):
            action = group.add_argument(opt, dest=dest, type=text_parser(typ), default=default,
                                        help=f"{help_} (default: {default})")
        elif origin is typing.Literal:
            choices = typing.get_args(typ)
            action = group.add_argument(opt, dest=dest, choices=choices, default=default,
                                        help=f"{help_} (default: {default})")
        else:
            continue  # nested / complex fields are not exposed on the command line
        setattr(action, "acevis_field", (cls, f.name, typ))  # noqa: B010  # the schema behind the option


def config_from_args(cls: type[T], args: argparse.Namespace, prefix: str = "", **overrides: Any) -> T:
    """Build ``cls`` from parsed arguments added by :func:`add_config_arguments`."""
    kwargs: dict[str, Any] = {}
    for f in dataclasses.fields(cls):  # type: ignore[arg-type]
        dest = prefix.replace("-", "_") + f.name
        if hasattr(args, dest):
            kwargs[f.name] = getattr(args, dest)
    kwargs.update(overrides)
    return cls(**kwargs)


def config_to_dict(cfg: Any) -> dict[str, Any]:
    """A JSON-able dict of a (nested) dataclass config."""
    def conv(v: Any) -> Any:
        if dataclasses.is_dataclass(v) and not isinstance(v, type):
            return {f.name: conv(getattr(v, f.name)) for f in dataclasses.fields(v)}
        if isinstance(v, tuple | list):
            return [conv(x) for x in v]
        if isinstance(v, dict):
            return {str(k): conv(x) for k, x in v.items()}
        if hasattr(v, "tolist"):
            return v.tolist()
        return v
    return conv(cfg)
