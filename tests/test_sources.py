"""The source registry (acevis/sources.py): specs parsed once, one-line errors naming the choices,
picklable factories that build the source (analytic factory, a recorded bag), help text."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

from acevis.sources import (
    BagOptions,
    BagSourceFactory,
    ImportedSourceFactory,
    SimSourceFactory,
    SourceSpecError,
    describe_sources,
    parse_source,
)

FACTORY = "test_eval_fixtures:SeededSource"


def test_each_kind_parses_into_its_spec(tmp_path):
    bag = tmp_path / "s.mcap"
    bag.write_bytes(b"")
    assert parse_source("sim") == parse_source(" sim ")
    assert (parse_source("sim").kind, parse_source("sim").arg) == ("sim", "")
    spec = parse_source(f"bag:{bag}")
    assert (spec.kind, spec.arg, str(spec)) == ("bag", str(bag), f"bag:{bag}")
    spec = parse_source(FACTORY)
    assert (spec.kind, spec.arg) == ("factory", FACTORY)


@pytest.mark.parametrize("text, words", [
    ("nope", ["unknown source 'nope'", "sim (", "bag:PATH (", "MODULE:FACTORY ("]),
    ("sim:", ["unknown source 'sim:'"]),
    ("bag:", ["give the bag after 'bag:'"]),
    ("bag:/no/such/session.mcap", ["bag file not found: /no/such/session.mcap"]),
    ("nowhere:Thing", ["cannot import 'nowhere:Thing'", "nowhere"]),
    ("acevis.sources:FACTORY_KIND", ["is not a callable"]),
])
def test_bad_specs_are_one_line_errors(text, words):
    with pytest.raises(SourceSpecError) as e:
        parse_source(text)
    msg = str(e.value)
    assert len(msg.splitlines()) == 1 and all(w in msg for w in words), msg


def test_kinds_restrict_what_a_command_accepts(tmp_path):
    bag = tmp_path / "s.mcap"
    bag.write_bytes(b"")
    with pytest.raises(SourceSpecError, match=r"\(bag:PATH\) cannot be used here; the sources are: sim \(") as e:
        parse_source(f"bag:{bag}", ("sim", "factory"))
    assert "bag:PATH (" not in str(e.value).split("here;")[1]
    assert describe_sources(("sim",)) == "sim (the SAPIEN Panda scene)"


def test_factories_are_picklable_and_build_the_source():
    factory = parse_source(FACTORY).factory()
    assert isinstance(factory, ImportedSourceFactory)
    again = pickle.loads(pickle.dumps(factory))
    src = again()
    setup = src.reset(3)
    assert src.name == "seeded-analytic" and setup.seed == 3
    src.close()
    sim = pickle.loads(pickle.dumps(parse_source("sim").factory()))  # not called: no SAPIEN here
    assert isinstance(sim, SimSourceFactory) and sim.config is None


def test_a_bag_spec_builds_the_bag_source_with_its_options(tmp_path):
    import conftest

    from acevis.bag.writer import write_bag
    from acevis.core.geometry import Bbox, CameraIntrinsics
    from acevis.core.records import Observation
    from acevis.core.views import circle_views

    c, r = np.array([0.5, 0.0, 0.04]), 0.04
    bbox = Bbox.from_arrays(c - r, c + r)
    intr = CameraIntrinsics.from_fov(80, 60, 42.5)
    obs = [Observation(conftest.render_sphere_on_plane(intr, T, c, r), intr, T, stamp=0.4 * k)
           for k, T in enumerate(circle_views(bbox, 4))]
    path = write_bag(tmp_path / "s.mcap", obs, compression="none")  # no bbox stored in the bag
    factory = parse_source(f"bag:{path}").factory(BagOptions(target_bbox=bbox))
    assert isinstance(factory, BagSourceFactory)
    src = pickle.loads(pickle.dumps(factory))()
    try:
        assert len(src.frames) == 4 and np.allclose(src.reset(0).target_bbox.to_list(), bbox.to_list())
    finally:
        src.close()
    with pytest.raises(ValueError, match="no target bbox given"):
        parse_source(f"bag:{path}").factory()()


@pytest.mark.parametrize("command, kinds", [("run", ["sim (", "bag:PATH (", "MODULE:FACTORY ("]),
                                            ("eval", ["sim (", "MODULE:FACTORY ("]),
                                            ("export-bag", ["sim (", "MODULE:FACTORY ("])])
def test_help_lists_the_source_kinds(capsys, command, kinds):
    from acevis.cli import main

    with pytest.raises(SystemExit) as e:
        main([command, "--help"])
    out = " ".join(capsys.readouterr().out.split())
    assert e.value.code == 0 and "--source SPEC" in out and all(k in out for k in kinds), out
