"""`acevis recover`: the files of a run SIGKILLed mid-episode come back complete (the MCAP with
summary/footer/CRCs, the RRD passing `rerun rrd verify`), cut-short files keep their readable
prefix, originals are never changed, and bad paths are one-line errors; `--allow-truncated` on
`acevis run --source bag:` warns how much of a cut bag is dropped."""

from __future__ import annotations

import hashlib
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import acevis.record as record
from acevis.cli import main as cli
from acevis.record.recover import RecoverError, mcap_prefix, recover_file
from acevis.record.recover_rrd import rrd_frames
from acevis.record.rrd_reader import read_rrd, verify_rrd

TESTS = Path(__file__).resolve().parent

_CHILD = textwrap.dedent("""
    import sys
    sys.path.insert(0, {tests!r})
    from record_fixtures import make_episode
    from acevis.record.sinks import make_sinks
    start, steps, end = make_episode(n_steps=4, width=160, height=120)
    sinks = make_sinks({out!r}, threaded=False)   # the two files `acevis run` writes
    sinks.start(start)
    for r in steps[:2]:
        sinks.step(r)
    print("steps written", flush=True)
    sys.stdin.read()  # killed here, mid-episode
""")


def _sha(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def killed_run(tmp_path_factory) -> Path:
    """A run folder whose writer was SIGKILLed after 2 of 4 steps."""
    out = tmp_path_factory.mktemp("killed") / "run"
    proc = subprocess.Popen([sys.executable, "-c", _CHILD.format(tests=str(TESTS), out=str(out))],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "steps written"
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(timeout=60)
    assert proc.returncode == -signal.SIGKILL
    assert verify_rrd(out / "episode.rrd").returncode != 0  # the killed run's .rrd has no footer
    assert record.open(out).truncated
    return out


def test_recover_a_killed_run_folder(killed_run, tmp_path, capsys):
    run = tmp_path / "run"
    run.mkdir()
    for n in ("episode.mcap", "episode.rrd"):
        (run / n).write_bytes((killed_run / n).read_bytes())
    before = {n: _sha(run / n) for n in ("episode.mcap", "episode.rrd")}
    assert cli(["recover", str(run)]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) == 2, out
    assert "episode.recovered.mcap: kept" in out[0] and "2 steps (0-1)" in out[0] and "dropped 0 of" in out[0]
    assert "episode.recovered.rrd: kept" in out[1] and "passes rerun rrd verify" in out[1]
    assert {n: _sha(run / n) for n in before} == before  # the originals are untouched

    fixed = record.open(run / "episode.recovered.mcap")
    orig = record.open(run / "episode.mcap")
    assert not fixed.truncated and not fixed.corrupt and fixed.end is None  # complete file, episode cut short
    assert [s.step for s in fixed.steps] == [0, 1]
    for a, b in zip(orig.steps, fixed.steps, strict=True):
        np.testing.assert_array_equal(a.observation.depth, b.observation.depth)
        np.testing.assert_array_equal(a.tsdf.tsdf, b.tsdf.tsdf)
    from mcap.reader import make_reader

    with open(run / "episode.recovered.mcap", "rb") as f:  # the indexed reader needs the summary
        stats = make_reader(f, validate_crcs=True).get_summary().statistics
    assert stats.message_count == sum(mcap_prefix(run / "episode.mcap").messages.values())

    res = verify_rrd(run / "episode.recovered.rrd")  # footers checked
    assert res.returncode == 0, res.stdout + res.stderr
    rrd = read_rrd(run / "episode.recovered.rrd")
    assert rrd.steps() == [0, 1] and rrd.depth_image_sizes() == {0: (160, 120), 1: (160, 120)}
    assert rrd.has_blueprint and rrd.recording_id == read_rrd(run / "episode.rrd").recording_id


def test_in_place_keeps_the_original_and_complete_files_are_left_alone(killed_run, tmp_path, capsys):
    run = tmp_path / "run"
    run.mkdir()
    for n in ("episode.mcap", "episode.rrd"):
        (run / n).write_bytes((killed_run / n).read_bytes())
    sha = _sha(run / "episode.mcap")
    assert cli(["recover", str(run), "--in-place"]) == 0
    assert _sha(run / "episode.mcap.orig") == sha and (run / "episode.rrd.orig").is_file()
    assert not record.open(run).truncated and verify_rrd(run / "episode.rrd").returncode == 0
    capsys.readouterr()
    assert cli(["recover", str(run)]) == 0  # now complete: nothing to do, nothing written
    out = capsys.readouterr().out
    assert out.count("already complete") == 2 and not list(run.glob("*.recovered.*"))
    assert cli(["recover", str(run), "--in-place"]) == 0  # complete files need no backup either


def test_cut_short_files_keep_their_readable_prefix(killed_run, tmp_path):
    mcap = (killed_run / "episode.mcap").read_bytes()
    rrd = (killed_run / "episode.rrd").read_bytes()
    rng = np.random.default_rng(11)
    n_steps = []
    for i, frac in enumerate(sorted(rng.uniform(0.3, 0.98, 3))):
        p = tmp_path / f"cut{i}.mcap"
        p.write_bytes(mcap[: int(len(mcap) * frac)])
        rec = recover_file(p)
        assert rec.status == "recovered" and rec.output == tmp_path / f"cut{i}.recovered.mcap"
        assert 0 < rec.dropped_bytes < len(mcap) and rec.kept_bytes == mcap_prefix(p).kept_bytes
        ep = record.open(rec.output)
        assert not ep.truncated and [s.step for s in ep.steps] == rec.steps
        n_steps.append(len(rec.steps))
        q = tmp_path / f"cut{i}.rrd"
        q.write_bytes(rrd[: int(len(rrd) * frac)])
        r = recover_file(q)
        assert r.dropped_bytes == len(rrd[: int(len(rrd) * frac)]) - rrd_frames(q).kept_bytes
        assert verify_rrd(r.output).returncode == 0 and set(r.steps) <= {0, 1}
    assert n_steps == sorted(n_steps) and n_steps[-1] >= 1  # a longer prefix never holds fewer steps


def test_bad_paths_are_one_line_errors(tmp_path, capsys):
    (tmp_path / "empty.mcap").write_bytes(b"")
    (tmp_path / "junk.rrd").write_bytes(b"not an rrd at all, just text\n")
    (tmp_path / "header.rrd").write_bytes(b"RRF2\x00\x29\x00\x00\x01\x02\x00\x00")
    (tmp_path / "folder").mkdir()
    import sqlite3

    with sqlite3.connect(tmp_path / "session.db3") as db:
        db.execute("create table messages (x)")
    cases = [([str(tmp_path / "missing")], 2, "no such file or folder"),
             ([str(tmp_path / "folder")], 2, "a folder without episode.mcap or episode.rrd"),
             ([str(tmp_path / "empty.mcap")], 1, "the file is empty"),
             ([str(tmp_path / "junk.rrd")], 1, "neither an MCAP nor an RRD file"),
             ([str(tmp_path / "header.rrd")], 1, "nothing to recover: no complete frame"),
             ([str(tmp_path / "session.db3")], 1, "a sqlite3 bag")]
    for argv, code, words in cases:
        assert cli(["recover", *argv]) == code, argv
        err = capsys.readouterr().err.strip()
        assert err.startswith("acevis recover: error: ") and words in err and "\n" not in err, err
    with pytest.raises(RecoverError, match="not an MCAP file"):
        recover_file(_write(tmp_path / "x.mcap", b"\x89MCAP0\r\n" + b"\xff" * 40))


def _write(p: Path, data: bytes) -> Path:
    p.write_bytes(data)
    return p


def test_run_allow_truncated_warns_what_is_dropped(tmp_path, capsys):
    import conftest

    from acevis.bag.writer import write_bag
    from acevis.cli import _command_parser
    from acevis.commands.run import build_source
    from acevis.core.geometry import Bbox, CameraIntrinsics
    from acevis.core.records import Observation
    from acevis.core.views import circle_views

    c, r = np.array([0.5, 0.0, 0.04]), 0.04
    bbox = Bbox.from_arrays(c - r, c + r)
    intr = CameraIntrinsics.from_fov(160, 120, 42.5)
    obs = [Observation(conftest.render_sphere_on_plane(intr, T, c, r), intr, T, stamp=0.4 * k)
           for k, T in enumerate(circle_views(bbox, 5))]
    data = write_bag(tmp_path / "full.mcap", obs, target_bbox=bbox, compression="none", chunk_size=20_000).read_bytes()
    cut = _write(tmp_path / "cut.mcap", data[: int(len(data) * 0.7)])
    argv = ["--source", f"bag:{cut}", "--bbox", ",".join(str(v) for v in bbox.to_list())]
    parser, _ = _command_parser("run", argv)
    with pytest.raises(SystemExit, match=r"cut.mcap: the file is truncated .* Pass --allow-truncated"):
        build_source(parser.parse_args(argv))
    src = build_source(parser.parse_args([*argv, "--allow-truncated"]))
    err = capsys.readouterr().err
    kept = mcap_prefix(cut)
    n = kept.messages["/camera/depth/image_rect_raw"]
    assert n == len(src.frames) and f"using the {n} messages on /camera/depth/image_rect_raw" in err, err
    assert f"the last {len(cut.read_bytes()) - kept.kept_bytes} of {len(cut.read_bytes())} bytes" in err, err
    assert 1 <= len(src.frames) < 5
    src.close()
    full = build_source(parser.parse_args(["--source", f"bag:{tmp_path / 'full.mcap'}", "--allow-truncated"]))
    assert "warning" not in capsys.readouterr().err and len(full.frames) == 5  # an intact bag: no warning


SAMPLE_MCAP = Path(__file__).resolve().parent.parent / "recordings" / "sim-episode" / "episode.mcap"


@pytest.mark.parametrize("seed", range(12))
def test_a_damaged_summary_is_caught_and_recovered_whole(seed, tmp_path):
    """A flipped bit anywhere in the summary section (schemas, channels, indexes, statistics) is
    caught by the footer's summary CRC: the file is not called complete, its steps still read from
    the data section, and `recover` rewrites a complete copy with every step (never a traceback)."""
    import random
    import struct

    from acevis.record.mcap_reader import FOOTER_BYTES, read_episode

    data = SAMPLE_MCAP.read_bytes()
    size = len(data)
    _, _, start, _, _ = struct.unpack("<BQQQI", data[size - 8 - FOOTER_BYTES: size - 8])
    rng = random.Random(seed)
    b = bytearray(data)
    b[rng.randrange(start, size - 8 - 4)] ^= 1 << rng.randrange(8)
    damaged = tmp_path / "episode.mcap"
    damaged.write_bytes(bytes(b))
    original = read_episode(SAMPLE_MCAP)
    ep = read_episode(damaged)
    assert not ep.complete and ("summary" in ep.problem or "corrupt" in ep.problem), ep.problem
    assert [s.step for s in ep.steps] == [s.step for s in original.steps]
    rec = recover_file(damaged)
    assert rec.status == "recovered" and rec.output is not None
    back = read_episode(rec.output)
    assert back.complete and [s.step for s in back.steps] == [s.step for s in original.steps]
    np.testing.assert_array_equal(back.steps[-1].observation.depth, original.steps[-1].observation.depth)
    np.testing.assert_array_equal(back.steps[-1].tsdf.tsdf, original.steps[-1].tsdf.tsdf)
