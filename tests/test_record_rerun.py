"""RerunSink: what the .rrd holds (read back with rerun.chunk.RrdReader), rerun rrd verify, SIGKILL."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from record_fixtures import make_episode

from acevis.record.rerun_sink import RerunSink
from acevis.record.rrd_reader import read_rrd, verify_rrd

TESTS = Path(__file__).parent


@pytest.fixture(scope="module", autouse=True)
def strict_rerun():
    import rerun as rr

    rr.set_strict_mode(True)  # bad data raises instead of warning
    yield
    rr.set_strict_mode(False)


@pytest.fixture(scope="module")
def episode():
    return make_episode(n_steps=3)


def _write(path: Path, episode, **kw) -> RerunSink:
    start, steps, end = episode
    sink = RerunSink(path, **kw)
    sink.start(start)
    for r in steps:
        sink.step(r)
    sink.end(end)
    sink.close()
    return sink


@pytest.fixture(scope="module")
def rrd(episode, tmp_path_factory):
    sink = _write(tmp_path_factory.mktemp("rrd") / "ep0", episode)
    assert sink.path.name == "episode.rrd"
    return sink.path


def test_rrd_holds_the_layout(episode, rrd):
    start, steps, end = episode
    c = read_rrd(rrd)
    assert c.recording_id == start.episode_id and c.application_id == "acevis" and c.has_blueprint
    assert {"step", "sim_time"} <= c.timelines
    assert c.steps() == [0, 1, 2]
    expected = {
        "/world", "/world/scene/target_sphere/mesh", "/world/scene/table/mesh", "/world/target_bbox", "/world/base",
        "/world/tsdf/mesh", "/world/tsdf/bounds", "/world/camera", "/world/camera/depth", "/world/grasps",
        "/world/grasps/best", "/world/chosen", "/world/chosen/imagined_depth", "/world/chosen/quality_map",
        "/world/executed_grasp", "/metrics/best_quality", "/metrics/max_score", "/metrics/chosen_score",
        "/metrics/scores", "/metrics/timings/plan", "/episode", "/episode/log",
        *(f"/world/candidates/{i}" for i in range(16)),
    }
    assert expected <= c.entity_paths, sorted(expected - c.entity_paths)
    cam = c.entities["/world/camera"]
    assert {"Pinhole:image_from_camera", "Transform3D:translation"} <= cam.components
    # candidate scores as values, one per step that had candidates
    cand = c.entities["/world/candidates/3"]
    scores = [v for _, v in cand.rows["score"]]
    assert np.allclose(scores, [steps[0].candidates[3].score, steps[1].candidates[3].score])
    assert [v for _, v in cand.rows["reachable"]] == [False, False]  # i % 5 == 3 is unreachable in the fixture
    # the stopping step has no candidates: the old ones are cleared
    assert any(s == 2 for s, _ in cand.rows.get("Clear:is_recursive", []))
    # metrics equal what the records say
    assert c.scalars("/metrics/best_quality") == {r.step: r.best_quality for r in steps}
    assert c.scalars("/metrics/scores") == {r.step: [cv.score for cv in r.candidates] for r in steps[:2]}
    assert {"/world/candidates/0/imagined_depth", "/world/candidates/15/quality_map"} <= c.entity_paths
    assert c.properties("episode")["policy"] == "ace-nbv"
    assert c.properties("outcome")["outcome"] == end.outcome.value


def test_depth_images_sizes_and_values(episode, rrd):
    _, steps, _ = episode
    c = read_rrd(rrd)
    assert c.depth_image_sizes() == {0: (640, 480), 1: (640, 480), 2: (640, 480)}
    assert c.depth_image_sizes("/world/chosen/imagined_depth") == {0: (40, 30), 1: (40, 30)}
    for k, d in c.depth_images().items():  # PNG of millimetres: 0.5 mm rounding
        assert d.shape == (480, 640)
        assert np.abs(d - steps[k].observation.depth).max() <= 0.0005 + 1e-6
    assert "EncodedDepthImage:blob" in c.entities["/world/camera/depth"].components


@pytest.mark.parametrize("fmt", ["u16", "f32"])
def test_raw_depth_formats(episode, tmp_path, fmt):
    _, steps, _ = episode
    c = read_rrd(_write(tmp_path / f"{fmt}.rrd", episode, depth_format=fmt, candidate_images=False).path)
    got = c.depth_images()
    tol = 0.0005 + 1e-6 if fmt == "u16" else 0.0
    for k, d in got.items():
        assert np.abs(d - steps[k].observation.depth).max() <= tol
    assert c.verified_steps == [0, 1, 2]
    # without candidate images only the chosen view's maps are logged
    assert not any(p.endswith(("/imagined_depth", "/quality_map")) for p in c.entity_paths if "candidates" in p)


def test_every_candidates_maps_at_every_step_read_back_exactly(episode, rrd):
    """Each candidate's imagined depth (float32 metres) and quality map (the exact values beside
    the RGBA image the web app's colours give) under its candidate entity, at every step, equal to
    what the engine computed; the stopping step (no candidates) clears them; the blueprint that
    the file opens with has one candidate tab per candidate."""
    import rerun.chunk as rc

    from acevis.record import layout as L
    from acevis.record.palette import quality_map_rgba

    _, steps, _ = episode
    c = read_rrd(rrd)
    assert c.candidates() == list(range(16)) and c.verified_steps == [0, 1, 2]
    n = 0
    for r in steps:
        for i, cv in enumerate(r.candidates):
            depth = c.depth_images(L.rr_candidate_depth(i))[r.step]
            assert depth.shape == (30, 40) and np.array_equal(depth, cv.imagined_depth)
            q = c.quality_maps(L.rr_candidate_quality(i))[r.step]
            assert q.shape == (30, 40) and np.array_equal(q, cv.quality_map, equal_nan=True)
            img = c.images(L.rr_candidate_quality(i))[r.step]
            assert img.shape == (30, 40, 4) and np.array_equal(img, quality_map_rgba(cv.quality_map))
            assert c.entities[L.rr_candidate_quality(i)].latest("max_quality") is not None
            n += 1
    assert n == 32 and np.isnan(steps[0].candidates[0].quality_map).any()  # NaN (no grasp) survives
    assert all(2 not in c.depth_images(L.rr_candidate_depth(i)) for i in range(16))
    assert [s for s, _ in c.entities[L.rr_candidate(5)].rows["Clear:is_recursive"]] == [2]
    bps = rc.RrdReader(rrd).blueprints()
    assert len(bps) == 2  # at the start (no candidates known), then with the 16 tabs at step 0


def test_a_changed_candidate_map_fails_its_steps_digest(rrd):
    """The step digest covers every candidate's maps: a reader that sees one quality value of one
    candidate differ names that step as damaged and serves none of it."""
    import warnings

    from acevis.record import layout as L
    from acevis.record.encoding import rrd as E
    from acevis.record.rrd_reader import _digest_value, check_step_digests

    c = read_rrd(rrd)
    assert _digest_value(c, E.DIGEST_PARTS["candidate_depth"][0], "DepthImage:buffer", np.uint8, 0).size == 16 * 1200 * 4
    ent = c.entities[L.rr_candidate_quality(7)]
    ent.rows["values"] = [(s, [v + 1e-3 for v in vals] if s == 1 else vals) for s, vals in ent.rows["values"]]
    c.verified_steps, c.damaged_steps = [], {}
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        check_step_digests(c)
    assert c.verified_steps == [0, 2] and list(c.damaged_steps) == [1]
    assert "candidate maps" in c.damaged_steps[1] and any("damaged steps left out" in str(x.message) for x in w)
    assert 1 not in c.depth_images(L.rr_candidate_depth(3))


def test_rerun_rrd_verify_accepts_the_file(rrd):
    res = verify_rrd(rrd)
    assert res.returncode == 0, res.stdout + res.stderr


_CHILD = textwrap.dedent("""
    import sys
    sys.path.insert(0, {tests!r})
    from record_fixtures import make_episode
    from acevis.record.rerun_sink import RerunSink
    start, steps, end = make_episode(n_steps=4, width=160, height=120)
    sink = RerunSink({path!r})
    sink.start(start)
    for r in steps[:2]:
        sink.step(r)
    print("steps written", flush=True)
    sys.stdin.read()
""")


def test_sigkill_leaves_a_readable_rrd(tmp_path):
    path = tmp_path / "killed.rrd"
    proc = subprocess.Popen([sys.executable, "-c", _CHILD.format(tests=str(TESTS), path=str(path))],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "steps written"
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(timeout=30)
    c = read_rrd(path)
    assert c.steps() == [0, 1]
    assert c.depth_image_sizes() == {0: (160, 120), 1: (160, 120)}
    res = verify_rrd(path, check_footers=False)  # no footer: the process never closed the file
    assert res.returncode == 0, res.stdout + res.stderr


def test_second_episode_needs_a_template(episode, tmp_path):
    start = episode[0]
    sink = RerunSink(tmp_path / "one.rrd")
    sink.start(start)
    with pytest.raises(RuntimeError, match="episode_id"):
        sink.start(start)
    sink.close()
    sink.close()  # idempotent


@pytest.mark.slow
def test_default_blueprint_in_a_headless_viewer(rrd):
    """The Rerun viewer (headless, lavapipe) opens the file with our blueprint: every view there
    (one tab per candidate in the candidate panel), none reporting a visualisation problem, and the
    real-depth view and the first candidate's quality map actually show an image."""
    import io
    import socket
    import time

    from PIL import Image
    from rerun.experimental import ViewerClient

    from acevis.record.rrd_reader import rerun_cli

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    viewer = ViewerClient.spawn(headless=True, port=port, hide_welcome_screen=True, executable_path=rerun_cli())
    try:
        viewer.open(str(rrd))
        deadline = time.time() + 60
        while time.time() < deadline and not viewer.get_state().views:
            time.sleep(0.5)
        viewer.set_time("step", sequence=1, play_state="paused")
        time.sleep(2)
        state = viewer.get_state()
        views = {v.name: v for v in state.views}
        panels = {f"candidate {i}: {m}" for i in range(16) for m in ("imagined depth", "quality map")}
        assert set(views) == {"scene", "real depth", "imagined depth (chosen view)", "quality map (chosen view)",
                              "best grasp quality", "view scores (max, chosen, every candidate)",
                              "stage timings (s)", *panels}
        assert all(not v.reports for v in state.views), {v.name: v.reports for v in state.views if v.reports}
        for name in ("real depth", "candidate 0: quality map"):  # the first candidate tab is open
            png = viewer.take_screenshot(views[name].view_id, max_size=400)
            img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), np.float64)
            assert img.std() > 10, name  # an image, not an empty panel
    finally:
        viewer.quit()


@pytest.fixture(scope="module")
def sample_rrd(tmp_path_factory):
    """The bundled sample episode logged again by today's sink (so it carries step digests)."""
    import acevis.record as record
    from acevis.record.rerun_sink import RerunSink

    ep = record.open(Path(__file__).resolve().parent.parent / "recordings" / "sim-episode" / "episode.mcap")
    p = tmp_path_factory.mktemp("rrd") / "episode.rrd"
    with RerunSink(p) as s:
        s.start(ep.start)
        for st in ep.steps:
            s.step(st)
        s.end(ep.end)
    return p, ep


def test_every_step_carries_a_digest_that_reads_back(sample_rrd):
    from acevis.record.rrd_reader import read_rrd

    path, ep = sample_rrd
    c = read_rrd(path)
    assert c.verified_steps == [s.step for s in ep.steps] and not c.damaged_steps


@pytest.mark.parametrize("seed", range(24))
def test_a_flipped_bit_is_a_clear_error_a_named_damaged_step_or_harmless(sample_rrd, tmp_path, seed):
    """Rerun's format has no checksums: a flip is refused in one line, or the step it hit is named
    and left out (its depth and mesh never served changed), or it hit nothing the digest covers;
    never a traceback or a crash of this process."""
    import random
    import warnings

    from acevis.record.rrd_reader import read_rrd
    from acevis.record.serialize import RecordFormatError

    path, ep = sample_rrd
    good = read_rrd(path)
    data = bytearray(path.read_bytes())
    rng = random.Random(seed)
    data[rng.randrange(64, len(data))] ^= 1 << rng.randrange(8)
    bad = tmp_path / "episode.rrd"
    bad.write_bytes(bytes(data))
    try:
        with warnings.catch_warnings(record=True) as w:
            warnings.simplefilter("always")
            c = read_rrd(bad)
    except RecordFormatError as e:
        assert str(bad) in str(e) and "\n" not in str(e)
        return
    assert set(c.verified_steps) | set(c.damaged_steps) == set(good.verified_steps)
    if c.damaged_steps:
        assert any("damaged steps left out" in str(x.message) for x in w)
    depth_good, depth = good.depth_images(), c.depth_images()
    for s in c.verified_steps:
        np.testing.assert_array_equal(depth[s], depth_good[s])
    assert not set(depth) & set(c.damaged_steps)


@pytest.mark.parametrize("byte", [2, 6])
def test_a_damaged_frame_kind_that_stops_the_decoder_is_refused_not_read_short(sample_rrd, tmp_path, byte):
    """A flip in a frame's kind makes Rerun's decoder stop there, log an error and exit 0, so the
    rest of the file (every step) would be silently unread: read_rrd refuses it in one line naming
    the byte, and acevis recover refuses it too (an .rrd cannot be repaired from the inside)."""
    from acevis.record.recover_rrd import RRD_FRAME_HEADER, RRD_HEADER_BYTES, rrd_frames
    from acevis.record.recovery import RecoverError
    from acevis.record.serialize import RecordFormatError

    path, _ = sample_rrd
    data = bytearray(path.read_bytes())
    offsets, off = [], RRD_HEADER_BYTES
    for _ in range(rrd_frames(path).frames):
        offsets.append(off)
        off += RRD_FRAME_HEADER.size + RRD_FRAME_HEADER.unpack_from(data, off)[1]
    at = offsets[len(offsets) // 3]
    data[at + byte] ^= 4
    bad = tmp_path / "episode.rrd"
    bad.write_bytes(bytes(data))
    with pytest.raises(RecordFormatError) as e:
        read_rrd(bad)
    msg = str(e.value)
    assert str(bad) in msg and f"stops at byte {at}" in msg and "\n" not in msg
    from acevis.record.recover_rrd import recover_rrd

    with pytest.raises(RecoverError, match=f"stops at byte {at}"):
        recover_rrd(bad)
    assert not (tmp_path / "episode.recovered.rrd").exists()
