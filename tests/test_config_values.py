"""One parser of typed config values (acevis/config.py): KEY=VALUE and --field options read the
same text into the same values, and bad text is a one-line error naming the field."""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from typing import Literal

import pytest

from acevis.config import ConfigError, add_config_arguments, config_from_args, parse_assignments, parse_value


@dataclass
class Demo:
    n: int = 3
    """a count"""
    gain: float = 0.5
    angles: tuple[float, ...] = (15.0, 30.0)
    mode: Literal["grid", "exact"] = "grid"
    flag: bool = True
    name: str = ""
    cap: int | None = None


@pytest.mark.parametrize("typ, text, value", [
    (int, "7", 7), (float, "2.5", 2.5), (str, "a=b", "a=b"),
    (bool, "yes", True), (bool, "OFF", False), (bool, "1", True),
    (tuple[float, ...], "10, 20,", (10.0, 20.0)), (tuple[int, ...], "1,2", (1, 2)),
    (Literal["grid", "exact"], "exact", "exact"), (int | None, "none", None), (int | None, "4", 4),
])
def test_parse_value(typ, text, value):
    assert parse_value(typ, text) == value


@pytest.mark.parametrize("typ, text, msg", [
    (int, "abc", "expected an integer, got 'abc'"), (float, "x", "expected a number, got 'x'"),
    (bool, "maybe", "expected true or false, got 'maybe'"),
    (tuple[float, ...], "15,x", "expected comma-separated values, each a number, got '15,x'"),
    (Literal["grid", "exact"], "fast", "expected one of grid, exact, got 'fast'"),
    (dict, "{}", "cannot be given as text"),
])
def test_parse_value_errors(typ, text, msg):
    with pytest.raises(ValueError, match=msg.replace("(", r"\(")):
        parse_value(typ, text)


def test_key_value_and_options_give_the_same_config():
    pairs = ["n=5", "gain=0.25", "angles=10,20", "mode=exact", "flag=false", "name=x"]
    from_pairs = Demo(**parse_assignments(Demo, pairs))
    p = argparse.ArgumentParser()
    add_config_arguments(p, Demo)
    args = p.parse_args(["--n", "5", "--gain", "0.25", "--angles", "10,20", "--mode", "exact", "--no-flag",
                         "--name", "x"])
    assert config_from_args(Demo, args) == from_pairs == Demo(5, 0.25, (10.0, 20.0), "exact", False, "x")


def test_key_value_errors_name_the_owner_and_field():
    with pytest.raises(ConfigError, match=r"^expected KEY=VALUE, got 'n'$"):
        parse_assignments(Demo, ["n"])
    with pytest.raises(ConfigError, match=r"^policy 'demo' has no parameter 'm'; it has \['angles', "):
        parse_assignments(Demo, ["m=1"], owner="policy 'demo'")
    with pytest.raises(ConfigError, match=r"^Demo parameter 'n': expected an integer, got 'x'$"):
        parse_assignments(Demo, ["n=x"])
    assert parse_assignments(Demo, ["cap=none", "cap=2"]) == {"cap": 2}


def test_a_bad_option_is_argparse_one_line(capsys):
    p = argparse.ArgumentParser(prog="demo")
    add_config_arguments(p, Demo)
    with pytest.raises(SystemExit):
        p.parse_args(["--angles", "15,x"])
    assert "argument --angles: expected comma-separated values, each a number, got '15,x'" in capsys.readouterr().err
