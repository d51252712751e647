"""``--preset table1`` on `acevis eval` and `acevis run`: what it fills in, and that the command line wins."""

from __future__ import annotations

import json

import pytest

from acevis.cli import _command_parser, main
from acevis.config import explicit_dests
from acevis.core.policies import get_spec
from acevis.presets import PRESETS, get_preset, policy_values

TABLE1 = ["initial-view", "top-view", "fixed-traj", "breyer-ig", "ace-nbv-no-geo-ray", "ace-nbv-no-nvs",
          "ace-nbv", "giga-nbv"]


def _eval_configs(argv: list[str]):  # type: ignore[no-untyped-def]
    """What `acevis eval ARGV` would evaluate: (loop q_max, q_min, {policy: config})."""
    from acevis.commands.evaluate import apply_preset
    from acevis.eval.runner import resolve_policy_configs

    parser, _ = _command_parser("eval", argv)
    args = parser.parse_args(argv)
    args.explicit_options = explicit_dests(parser, argv)
    names = args.policies.split(",")
    if args.preset:
        apply_preset(args, names)
    return args.q_max, args.q_min, resolve_policy_configs(names, args.policy_arg)


def test_table1_reaches_each_policy_only_with_the_parameters_it_has():
    p = get_preset("table1")
    fixed = policy_values(p, get_spec("fixed-traj").config_cls, batch=True)
    assert fixed == {"detector": "model"}  # its own 30 deg circle stays; no imagination, no stop rule
    ace = policy_values(p, get_spec("ace-nbv").config_cls, batch=True)
    assert ace == {"detector": "model", "stop_on_no_gain": True, "polar_deg": (0.0, 15.0, 30.0, 45.0, 60.0),
                   "imagine_depth": False}
    assert "imagine_depth" not in policy_values(p, get_spec("ace-nbv").config_cls, batch=False)  # run logs it
    assert policy_values(p, get_spec("breyer-ig").config_cls) == {"detector": "model", "polar_deg": (0.0, 15.0, 30.0, 45.0, 60.0)}
    with pytest.raises(ValueError, match="unknown preset 'tabel1': choose one of table1"):
        get_preset("tabel1")


def test_eval_preset_fills_in_what_the_command_line_leaves_and_nothing_else():
    q_max, q_min, cfgs = _eval_configs(["--preset", "table1", "--policies", ",".join(TABLE1)])
    assert (q_max, q_min) == (0.9, 0.0)
    assert all(c.detector == "model" for c in cfgs.values())
    assert cfgs["fixed-traj"].polar_deg == get_spec("fixed-traj").config_cls().polar_deg
    for n in ("breyer-ig", "giga-nbv", "ace-nbv", "ace-nbv-no-nvs", "ace-nbv-no-geo-ray"):
        assert tuple(cfgs[n].polar_deg) == (0.0, 15.0, 30.0, 45.0, 60.0), n
    for n in ("ace-nbv", "ace-nbv-no-nvs", "ace-nbv-no-geo-ray"):
        assert cfgs[n].stop_on_no_gain and not cfgs[n].imagine_depth, n
    # without the preset: the defaults
    q_max, q_min, plain = _eval_configs(["--policies", "top-view,ace-nbv"])
    assert (q_max, q_min) == (0.95, 0.9) and plain["top-view"].detector == "geometric"
    assert not plain["ace-nbv"].stop_on_no_gain and tuple(plain["ace-nbv"].polar_deg) == (15.0, 30.0)


def test_what_the_command_line_sets_wins_over_the_preset():
    q_max, q_min, cfgs = _eval_configs(["--policies", "top-view,ace-nbv", "--q-min", "0.9", "--preset", "table1",
                                        "--policy-arg", "detector=geometric",
                                        "--policy-arg", "ace-nbv.polar_deg=15,30"])
    assert (q_max, q_min) == (0.9, 0.9)  # q_min given (even at its default value), q_max from the preset
    assert cfgs["top-view"].detector == "geometric" and cfgs["ace-nbv"].detector == "geometric"
    assert tuple(cfgs["ace-nbv"].polar_deg) == (15.0, 30.0) and cfgs["ace-nbv"].stop_on_no_gain


def test_an_unknown_preset_is_refused_in_one_line(capsys):
    with pytest.raises(SystemExit) as e:
        main(["eval", "--preset", "paper", "--policies", "top-view"])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert "--preset" in err and "'paper'" in err and "table1" in err


def test_every_preset_names_only_real_fields():
    """A renamed loop option or policy parameter must not silently drop out of a preset."""
    import dataclasses

    from acevis.core.loop import LoopConfig
    from acevis.core.policies import policy_specs
    from acevis.core.policies.base import CandidateViewConfig

    loop_fields = {f.name for f in dataclasses.fields(LoopConfig)}
    policy_fields = {f.name for s in policy_specs().values() for f in dataclasses.fields(s.config_cls)}
    for p in PRESETS.values():
        assert set(p.loop) <= loop_fields, p.name
        assert set(p.policy) | set(p.batch_only) <= policy_fields, p.name
        assert set(p.candidate_views) <= {f.name for f in dataclasses.fields(CandidateViewConfig)}, p.name
        from acevis.sim.config import SimConfig

        assert set(p.sim) <= {f.name for f in dataclasses.fields(SimConfig)}, p.name
        SimConfig(**p.sim)  # and valid values


def test_table2_sets_the_hard_scenes_on_eval_and_the_command_line_wins():
    import argparse

    from acevis.commands.evaluate import add_arguments, apply_preset

    for argv, scenes, lift in ((["--preset", "table2", "--policies", "top-view"], "hard", 0.05),
                               (["--preset", "table2", "--policies", "top-view", "--sim-scenes", "hard:cubby",
                                 "--sim-lift-height", "0.04"], "hard:cubby", 0.04)):
        parser = argparse.ArgumentParser()
        add_arguments(parser)
        args = parser.parse_args(argv)
        from acevis.config import explicit_dests

        args.explicit_options = explicit_dests(parser, argv)
        apply_preset(args, ["top-view"])
        assert (args.sim_scenes, args.sim_lift_height, args.reachable_only) == (scenes, lift, True)
        assert "top-view.detector=geometric" in args.policy_arg


@pytest.mark.sim
@pytest.mark.slow
def test_run_with_the_preset_records_its_values_in_config_json(tmp_path):
    out = tmp_path / "ep"
    rc = main(["run", "--policy", "ace-nbv", "--preset", "table1", "--seed", "3", "--out", str(out), "--t-max", "2",
               "--sim-width", "160", "--sim-height", "120", "--no-rrd", "--quiet"])
    assert rc == 0
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["preset"] == "table1"
    assert cfg["loop"]["q_max"] == 0.9 and cfg["loop"]["q_min"] == 0.0 and cfg["loop"]["t_max"] == 2
    pc = cfg["policy_config"]
    assert pc["detector"] == "model" and pc["stop_on_no_gain"] is True and pc["imagine_depth"] is True
    assert [float(a) for a in pc["polar_deg"]] == [0.0, 15.0, 30.0, 45.0, 60.0]


def test_the_paper_thresholds_on_the_learned_detector_get_a_note_naming_the_preset():
    from acevis.presets import threshold_hint

    note = threshold_hint(0.9, ["geometric", "model"], None)
    assert note is not None and "--preset table1" in note and "0.9" in note
    assert threshold_hint(0.9, ["model"], "table1") is None  # the preset was asked for
    assert threshold_hint(0.0, ["model"], None) is None  # executes anyway: nothing to warn about
    assert threshold_hint(0.9, ["geometric"], None) is None  # the antipodal detector's scale


def test_eval_prints_the_note_once_and_not_with_the_preset(tmp_path, capsys):
    base = ["eval", "--policies", "top-view", "--episodes", "1", "--workers", "0", "--no-progress",
            "--source", "test_eval_fixtures:SeededSource", "--t-max", "1", "--policy-arg", "detector=model"]
    assert main([*base, "--out", str(tmp_path / "a")]) == 0
    err = capsys.readouterr().err
    assert err.count("--preset table1 is the loop measured") == 1
    assert main([*base, "--preset", "table1", "--out", str(tmp_path / "b")]) == 0
    assert "--preset table1 is the loop measured" not in capsys.readouterr().err


def test_eval_preset_without_policies_runs_the_tables_eight_rows(tmp_path):
    """`acevis eval --preset table1` alone is Table 1: its 8 policies, in the table's order."""
    out = tmp_path / "t1"
    assert main(["eval", "--preset", "table1", "--episodes", "1", "--max-new", "0", "--workers", "0",
                 "--out", str(out), "--quiet"]) == 0
    config = json.loads((out / "config.json").read_text())
    assert config["policies"] == TABLE1
    assert list(PRESETS["table1"].policies) == TABLE1


def test_eval_without_policies_or_preset_is_refused_in_one_line(capsys):
    assert main(["eval", "--episodes", "1"]) != 0
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--policies is required" in err


def test_table1_paper_gives_each_baseline_its_own_detector_and_breyer_its_views():
    q_max, q_min, cfgs = _eval_configs(["--preset", "table1-paper", "--policies", ",".join(TABLE1)])
    assert (q_max, q_min) == (0.9, 0.0)
    for n in ("initial-view", "top-view", "fixed-traj", "breyer-ig", "giga-nbv"):
        assert cfgs[n].detector == "6dof" and cfgs[n].detector_quality == "raw", n
    for n in ("ace-nbv", "ace-nbv-no-nvs", "ace-nbv-no-geo-ray"):
        assert cfgs[n].detector == "model" and cfgs[n].stop_on_no_gain, n
        assert tuple(cfgs[n].polar_deg) == (0.0, 15.0, 30.0, 45.0, 60.0), n
    b = cfgs["breyer-ig"]
    assert tuple(b.polar_deg) == (15.0, 30.0) and b.n_azimuth == 8 and b.distance == 0.3  # active_grasp's sphere
    assert b.cost_weight == 0.0 and not b.render_depth and b.min_gain == 10.0
    # the command line still wins over a per-policy value
    _, _, over = _eval_configs(["--preset", "table1-paper", "--policies", "breyer-ig",
                                "--policy-arg", "breyer-ig.detector=geometric"])
    assert over["breyer-ig"].detector == "geometric"


def test_policies_command_names_each_policys_detector(capsys):
    assert main(["policies"]) == 0
    out = capsys.readouterr().out
    line = next(ln for ln in out.splitlines() if ln.strip().startswith("breyer-ig") and "geometric" in ln)
    assert line.split() == ["breyer-ig", "geometric", "model", "geometric", "6dof"]
    assert "6dof: the learned GIGA-style network" in out


@pytest.mark.parametrize("argv", [
    ["--preset", "table1-paper", "--policies", "top-view,breyer-ig", "--clear-pregrasp"],
    ["--preset", "table1-paper", "--policies", "top-view", "--no-reachable-only"],
    ["--policies", "top-view", "--reachable-only", "--no-clear-pregrasp", "--q-min", "0.5"],
])
def test_the_recorded_command_reproduces_the_run(argv):
    """`acevis eval`'s recorded command (config.json runs[].command), parsed again, gives the same loop
    and policy configs: a boolean flag keeps its sign (it was written inverted: --no-clear-pregrasp
    for a run with the check on)."""
    from acevis.commands.evaluate import apply_preset, command_line
    from acevis.eval.runner import resolve_policy_configs

    def resolved(args_list: list[str]):  # type: ignore[no-untyped-def]
        parser, _ = _command_parser("eval", args_list)
        args = parser.parse_args(args_list)
        args.explicit_options = explicit_dests(parser, args_list)
        if args.preset:
            apply_preset(args, args.policies.split(","))
        return args, (args.reachable_only, args.clear_pregrasp, args.q_min, args.q_max,
                      resolve_policy_configs(args.policies.split(","), args.policy_arg))

    args, first = resolved(argv)
    again = command_line(args)[2:]
    assert not any(a.startswith("--no-no-") for a in again)
    assert resolved(again)[1] == first
