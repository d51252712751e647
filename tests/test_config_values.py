"""One parser of typed config values (acevis/config.py): KEY=VALUE and --field options read the
same text into the same values, and bad text is a one-line error naming the field."""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from typing import Literal

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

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


# --- devices and hosts (issue 29: '--device banana', 'view --host 999.1.1.1') ---------------------

@settings(max_examples=200, deadline=None)
@given(text=st.one_of(st.text(max_size=12), st.sampled_from(["cpu", "cuda", "cuda:0", "cuda:7", "mps", "meta", "cpu:0",
                                                              "CPU", " cpu", "cuda:-1", "xla", ""])))
def test_a_device_is_one_this_machine_has_or_one_line_refused(text):
    import torch

    from acevis.config import ConfigError, check_device

    try:
        assert check_device(text, "--device") == text
    except ConfigError as e:
        assert "\n" not in str(e) and str(e).startswith("--device")
        return
    assert torch.device(text.strip()).type in ("cpu", "cuda")
    if torch.device(text.strip()).type == "cuda":
        assert torch.cuda.is_available()


@pytest.mark.parametrize("argv", [["run", "--policy", "top-view", "--device", "banana"],
                                  ["eval", "--policies", "top-view", "--device", "cuda:9", "--out", "X"],
                                  ["view", "--no-model", "--device", "banana"],
                                  ["view", "--no-model", "--host", "999.1.1.1"],
                                  ["view", "--no-model", "--host", "not a host name"],
                                  ["run", "--policy", "breyer-ig", "--polar-deg", ""]])
def test_devices_hosts_and_empty_view_sets_are_refused_before_any_work(argv, capsys, tmp_path, monkeypatch):
    from acevis.cli import main

    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "error" in err[0], err
    assert not any(tmp_path.iterdir()), list(tmp_path.iterdir())  # nothing written


def test_export_bag_never_overwrites_a_recording(tmp_path, capsys):
    from acevis.cli import main

    bag = tmp_path / "session.mcap"
    bag.write_bytes(b"a recording someone made")
    assert main(["export-bag", "--out", str(bag)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "exists" in err[0] and "--force" in err[0]
    assert bag.read_bytes() == b"a recording someone made"
    folder = tmp_path / "notabag"
    folder.mkdir()
    (folder / "keep.txt").write_text("mine")
    assert main(["export-bag", "--out", str(folder), "--force"]) == 2
    assert (folder / "keep.txt").read_text() == "mine" and "not a rosbag2 bag" in capsys.readouterr().err


@pytest.mark.parametrize("command", [["run", "--policy", "top-view"], ["eval", "--policies", "top-view", "--out", "X"],
                                     ["export-bag", "--out", "X.mcap"]])
@pytest.mark.parametrize("option", [["--sim-width", "0"], ["--sim-near", "5"], ["--sim-scenes", "hard:attic"],
                                    ["--sim-max-objects", "99"]])
def test_sim_options_are_refused_in_one_line(command, option, capsys, tmp_path, monkeypatch):
    from acevis.cli import main

    monkeypatch.chdir(tmp_path)
    assert main([*command, *option]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "SimConfig." in err[0], err


@settings(max_examples=60, deadline=None)
@given(v=st.one_of(st.integers(min_value=2**63), st.integers(max_value=-1)))
def test_whole_number_options_refuse_what_no_seed_can_be(v):
    from acevis.config import INT_MAX, non_negative_int

    with pytest.raises(argparse.ArgumentTypeError, match="expected a whole number"):
        non_negative_int(str(v))
    assert non_negative_int(str(INT_MAX)) == INT_MAX


@settings(max_examples=150, deadline=None)
@given(data=st.data())
def test_datagen_and_train_configs_refuse_out_of_range_numbers(data):
    """Every bounded field of DatagenConfig / TrainConfig, at a generated value outside its bounds
    (or NaN, inf): ConfigError in one line naming the field; inside them: accepted."""
    import dataclasses
    import math

    from acevis.train.datagen_config import DATAGEN_RANGES, DatagenConfig
    from acevis.train.trainer import TRAIN_RANGES, TrainConfig

    cls, ranges = data.draw(st.sampled_from([(DatagenConfig, DATAGEN_RANGES), (TrainConfig, TRAIN_RANGES)]))
    name = data.draw(st.sampled_from(sorted(ranges)))
    lo, hi, integer = ranges[name]
    outside = [v for v in ((lo - 1) if lo is not None else None, (hi * 10 + 1) if hi is not None else None) if v is not None]
    bad = data.draw(st.sampled_from(outside + ([math.nan, math.inf] if not integer else [0.5 + (lo or 0)])))
    if integer and isinstance(bad, float) and bad.is_integer():
        bad = int(bad)
    with pytest.raises(ConfigError) as e:
        cls(**{name: bad})
    assert f"{cls.__name__}.{name}" in str(e.value) and "\n" not in str(e.value)
    good = lo if lo is not None else 0
    if name not in ("distance_min", "distance_max"):  # those two are also bound to each other
        dataclasses.replace(cls(), **{name: int(good) if integer else float(good)})
