"""Generated, not listed: every option that a config class puts on a command line (every command,
every policy's options on ``acevis run``) gets the bad values of its type. Each must be refused,
by argparse or by the config class, with an error naming the field; none may be accepted. A new
option is covered without editing this file."""

from __future__ import annotations

import argparse
import typing

import pytest

from acevis.cli import COMMANDS, _command_parser
from acevis.config import ConfigError
from acevis.core.policies import policy_names

BAD_NUMBERS = ("nan", "inf", "-inf", "1e30", "-1e30", "", "abc", "1,2")
"""Not a finite number in any sane range, or not one number."""
BAD_TUPLES = ("", "nan", "1,inf", "abc", "1e30")
BAD_CHOICE = ("nope", "")


def config_actions() -> list[tuple[str, list[str], argparse.Action]]:
    """(command, argv that built its parser, action) for every config-class option."""
    out = []
    for name in COMMANDS:
        argvs = [["--policy", p] for p in policy_names()] if name == "run" else [[]]
        seen: set[str] = set()
        for argv in argvs:
            parser, _ = _command_parser(name, argv)
            for a in parser._actions:  # noqa: SLF001
                if getattr(a, "acevis_field", None) and a.option_strings[0] not in seen:
                    seen.add(a.option_strings[0])
                    out.append((name, argv, a))
    return out


ACTIONS = config_actions()


def bad_values(typ: object) -> tuple[str, ...]:
    if typ in (int, float):
        return BAD_NUMBERS
    if typing.get_origin(typ) is tuple:
        return BAD_TUPLES
    if typing.get_origin(typ) is typing.Literal:
        return BAD_CHOICE
    return ()


CASES = [(f"{cmd} {' '.join(argv)} {a.option_strings[0]} {v!r}".replace("  ", " "), a, v)
         for cmd, argv, a in ACTIONS for v in bad_values(a.acevis_field[2])]  # type: ignore[attr-defined]


def test_the_generated_cases_cover_every_command_with_options():
    commands = {c for c, _, _ in ACTIONS}
    assert {"run", "eval", "datagen", "train", "train-6dof", "calibrate"} <= commands
    assert len(CASES) > 300


@pytest.mark.parametrize("case,action,value", CASES, ids=[c for c, _, _ in CASES])
def test_a_bad_value_is_refused_naming_its_field(case, action, value):
    cls, field, typ = action.acevis_field
    try:
        if action.choices is not None:
            if value in action.choices:
                pytest.fail(f"{case}: a bad choice is one of the choices")
            return  # argparse refuses it: "invalid choice: 'nope' (choose from ...)"
        parsed = action.type(value) if action.type else value
    except (argparse.ArgumentTypeError, ValueError, TypeError) as e:
        assert str(e).strip(), f"{case}: refused without a message"
        return
    with pytest.raises(ConfigError) as err:
        cls(**{field: parsed})
    assert field in str(err.value), f"{case}: the error does not name {field!r}: {err.value}"


# --- the options a command adds itself (counts, seeds, ports, tolerances) -----------------------

NUMERIC_BAD = ("nan", "inf", "-inf", "1e30", "-1e30", "", "abc", "1,2", "-1", "99999999999999999999")
"""Bad for every number option here; -1 too: no count, seed, port or tolerance is negative."""


def command_actions() -> list[tuple[str, list[str], argparse.Action]]:
    """(command, argv, action) for every option of every command (and subcommand) that is not a
    config-class field and takes one value."""
    out = []

    def walk(name: str, argv: list[str], parser: argparse.ArgumentParser, seen: set[str]) -> None:
        for a in parser._actions:  # noqa: SLF001
            if isinstance(a, argparse._SubParsersAction):  # noqa: SLF001
                for sub_name, sub in a.choices.items():
                    walk(f"{name} {sub_name}", argv, sub, set())
            elif a.option_strings and a.nargs is None and not getattr(a, "acevis_field", None) \
                    and a.option_strings[0] not in seen and not isinstance(a, argparse._HelpAction):  # noqa: SLF001
                seen.add(a.option_strings[0])
                out.append((name, argv, a))

    for name in COMMANDS:
        for argv in ([["--policy", p] for p in policy_names()] if name == "run" else [[]]):
            parser, _ = _command_parser(name, argv)
            walk(name, argv, parser, set())
    return out


COMMAND_ACTIONS = command_actions()
NUMERIC = [(c, argv, a) for c, argv, a in COMMAND_ACTIONS if a.type is not None and a.type is not str]


def test_no_number_option_takes_a_bare_int_or_float():
    """A bare ``type=int``/``float`` accepts nan, inf or -1; every number option checks its range."""
    bare = [f"{c} {a.option_strings[0]}" for c, _, a in COMMAND_ACTIONS if a.type in (int, float)]
    assert not bare, f"options with a bare int/float type (use acevis.config.int_at_least / float_in): {bare}"
    assert len(NUMERIC) >= 15  # --workers, --episodes, --seed, --port, --tf-tolerance, ... of every command


@pytest.mark.parametrize("cmd,action", [(c, a) for c, _, a in NUMERIC],
                         ids=[f"{c} {a.option_strings[0]}" for c, _, a in NUMERIC])
def test_a_bad_number_is_refused_with_the_range_it_wants(cmd, action):
    """The option's own type refuses every bad value with a message that says what it expects."""
    for value in NUMERIC_BAD:
        with pytest.raises((argparse.ArgumentTypeError, ValueError)) as err:
            action.type(value)
        msg = str(err.value)
        assert msg.strip() and "expected" in msg and "\n" not in msg, f"{cmd} {action.option_strings[0]} {value!r}: {msg!r}"
    if action.default is not None and not isinstance(action.default, str):
        assert action.type(str(action.default)) == action.default  # the default itself passes its own check
