"""Seeded, bounded hostile inputs and how acevis must answer them (used by tests/test_fuzz_inputs.py
and scripts/fuzz_report.py, so the tests and docs/results/reliability.md count the same cases).

Every case gives an :class:`Outcome` whose ``kind`` is one of

- ``error``: a clear one-line error (the expected exception type, one line, naming the file,
  field or value);
- ``partial``: a load that says it is partial (``truncated``/``corrupt``, a recovered prefix, a
  bag opened with ``allow_truncated``) and holds exactly a prefix of the real data;
- ``intact``: the damage did not touch anything that is read (the load equals the original);
- and the failures: ``unclear`` (an error of the right type, but several lines or naming nothing),
  ``traceback`` (any other exception), ``silent`` (loaded as good but different from the
  original, or a bad value accepted), ``code_exec`` (a pickle payload ran).

Cases are grouped: ``mcap`` (the sample episode), ``recover`` (acevis recover on the same
variants), ``bag`` (a small ROS 2 bag), ``topics`` (wrong topics/frames), ``checkpoint``, ``cli``
(bad command-line values, in-process through :func:`acevis.cli.main`).
"""

from __future__ import annotations

import contextlib
import io
import os
import pickle
import traceback
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "recordings" / "sim-episode" / "episode.mcap"
BAD = ("unclear", "traceback", "silent", "code_exec")
KINDS = ("error", "partial", "intact", *BAD)


@dataclass
class Outcome:
    group: str
    case: str
    kind: str
    detail: str = ""


def clear(msg: str, *names: str) -> bool:
    """A one-line message that names at least one of ``names`` (all when none are given: any text)."""
    msg = msg.strip()
    return bool(msg) and "\n" not in msg and "Traceback" not in msg and (not names or any(n in msg for n in names))


def classify_error(e: BaseException, expected: tuple[type[BaseException], ...], *names: str) -> tuple[str, str]:
    if not isinstance(e, expected):
        return "traceback", "".join(traceback.format_exception_only(type(e), e)).strip()[:300]
    return ("error" if clear(str(e), *names) else "unclear"), str(e)[:300]


def variants(data: bytes, seed: int, n_cuts: int, n_flips: int) -> Iterator[tuple[str, bytes]]:
    """Seeded truncations (a few fixed tiny ones plus ``n_cuts`` random) and one-bit flips."""
    rng = np.random.default_rng(seed)
    cuts = [0, 5, 8, 40] + sorted(int(c) for c in rng.integers(41, len(data) - 1, n_cuts))
    for c in cuts[: 4 + n_cuts]:
        yield f"cut@{c}", data[:c]
    for _ in range(n_flips):
        b = bytearray(data)
        k = int(rng.integers(len(b)))
        bit = int(rng.integers(8))
        b[k] ^= 1 << bit
        yield f"flip@{k}.{bit}", bytes(b)


# -------------------------------------------------------------------------------------------------
# MCAP episode and acevis recover


def _steps_prefix(got: list[Any], orig: list[Any]) -> bool:
    if len(got) > len(orig):
        return False
    return all(a.step == b.step and np.array_equal(a.observation.depth, b.observation.depth, equal_nan=True)
               and np.array_equal(a.tsdf.tsdf, b.tsdf.tsdf) and np.array_equal(a.grasps.qualities, b.grasps.qualities)
               for a, b in zip(got, orig, strict=False))


def mcap_cases(tmp: Path, seed: int = 20261216, n_cuts: int = 8, n_flips: int = 25,
               recover: bool = True) -> Iterator[Outcome]:
    """The sample episode cut short and bit-flipped, read with acevis.record.open (and recovered)."""
    import acevis.record as record
    from acevis.record.recover import RecoverError, recover_file
    from acevis.record.serialize import RecordFormatError

    orig = record.open(SAMPLE)
    for name, data in variants(SAMPLE.read_bytes(), seed, n_cuts, n_flips):
        p = tmp / f"ep-{name.replace('@', '-')}.mcap"
        p.write_bytes(data)
        try:
            ep = record.open(p)
        except Exception as e:  # noqa: BLE001 - classified
            kind, detail = classify_error(e, (RecordFormatError, ValueError, OSError), p.name)
        else:
            flagged = ep.truncated or ep.corrupt
            same = _steps_prefix(ep.steps, orig.steps) and (flagged or len(ep.steps) == len(orig.steps))
            kind = ("partial" if flagged else "intact") if same else "silent"
            detail = ep.problem
        yield Outcome("mcap", name, kind, detail)
        if not recover:
            continue
        try:
            rec = recover_file(p)
        except Exception as e:  # noqa: BLE001
            kind, detail = classify_error(e, (RecoverError,), p.name)
        else:
            if rec.status == "complete":
                got = record.open(p)
                kind = "intact" if _steps_prefix(got.steps, orig.steps) and len(got.steps) == len(orig.steps) else "silent"
            else:
                assert rec.output is not None
                got = record.open(rec.output)
                ok = not got.truncated and not got.corrupt and _steps_prefix(got.steps, orig.steps)
                kind = "partial" if ok and [s.step for s in got.steps] == rec.steps else "silent"
                rec.output.unlink()
            detail = rec.summary()
        yield Outcome("recover", name, kind, detail)
        p.unlink()


# -------------------------------------------------------------------------------------------------
# bags


@dataclass
class BagFixture:
    path: Path
    bbox: Any
    depths: list[np.ndarray]
    poses: np.ndarray


def make_bag(tmp: Path, compression: str = "none") -> BagFixture:
    """Five views of the sphere scene (whole-millimetre depth) as a ROS 2 bag, several chunks."""
    import conftest

    from acevis.core.geometry import Bbox, CameraIntrinsics, look_at
    from acevis.core.records import Observation
    from acevis.core.views import circle_views
    from acevis.record.bag import write_bag

    center, radius = np.array([0.5, 0.0, 0.04]), 0.04
    bbox = Bbox.from_arrays(center - radius, center + radius)
    intr = CameraIntrinsics.from_fov(160, 120, 42.5)
    poses = np.concatenate([circle_views(bbox, 4), look_at([0.5, 0.0, 0.4], center)[None]])
    obs = []
    for k, T in enumerate(poses):
        d = conftest.render_sphere_on_plane(intr, T, center, radius)
        obs.append(Observation((np.round(d.astype(np.float64) * 1000.0) / 1000.0).astype(np.float32), intr, T,
                               stamp=0.4 * k))
    path = write_bag(tmp / f"bag-{compression}.mcap", obs, target_bbox=bbox, compression=compression,
                     chunk_size=20_000)
    return BagFixture(path, bbox, [o.depth for o in obs], poses)


def _bag_matches(src: Any, fx: BagFixture, prefix: bool) -> bool:
    n = len(src.frames)
    if n == 0 or n > len(fx.depths) or (not prefix and n != len(fx.depths)):
        return False
    views = src.recorded_views()
    return all(np.array_equal(src.depth(i), fx.depths[i]) and np.allclose(views[i], fx.poses[i], atol=1e-9)
               for i in range(n))


def bag_cases(tmp: Path, seed: int = 14, n_cuts: int = 6, n_flips: int = 14) -> Iterator[Outcome]:
    """A bag cut short and bit-flipped, opened as a BagSource strictly and with allow_truncated."""
    from acevis.record.bag_source import BagError, BagSource

    for comp in ("none", "zstd"):
        fx = make_bag(tmp, comp)
        for name, data in variants(fx.path.read_bytes(), seed, n_cuts // 2, n_flips // 2):
            p = tmp / f"bag-{comp}-{name.replace('@', '-')}.mcap"
            p.write_bytes(data)
            for allow in (False, True):
                case = f"{comp} {name}{' allow_truncated' if allow else ''}"
                try:
                    src = BagSource(p, fx.bbox, allow_truncated=allow)
                except Exception as e:  # noqa: BLE001
                    kind, detail = classify_error(e, (BagError,), p.name)
                else:
                    whole = _bag_matches(src, fx, prefix=False)
                    kind = "intact" if whole else ("partial" if allow and _bag_matches(src, fx, True) else "silent")
                    detail = f"{len(src.frames)} frames"
                    src.close()
                yield Outcome("bag", case, kind, detail)
            p.unlink()


def topic_cases(tmp: Path) -> Iterator[Outcome]:
    """Wrong topics and frames, and files of the other kind (an episode as a bag, a bag as an episode)."""
    import dataclasses

    import acevis.record as record
    from acevis.record.bag import BagTopics
    from acevis.record.bag_source import BagError, BagSource
    from acevis.record.serialize import RecordFormatError

    fx = make_bag(tmp, "zstd")
    base = BagTopics()
    wrong = {
        "depth topic missing": dict(depth_topic="/no/depth"),
        "info topic missing": dict(info_topic="/no/info"),
        "tf topics missing": dict(tf_topic="/no/tf", tf_static_topic="/no/tf_static"),
        "depth topic holds CameraInfo": dict(depth_topic=base.info_topic),
        "camera frame not in /tf": dict(camera_frame="no_such_camera", camera_frame_required=True),
        "base frame not in /tf": dict(base_frame="no_such_base"),
    }
    for name, over in wrong.items():
        try:
            BagSource(fx.path, fx.bbox, dataclasses.replace(base, **over)).close()
        except Exception as e:  # noqa: BLE001
            kind, detail = classify_error(e, (BagError, ValueError), *[str(v) for v in over.values()])
        else:
            kind, detail = "silent", "accepted"
        yield Outcome("topics", name, kind, detail)
    for name, fn, expected, names in (
        ("episode opened as a bag", lambda: BagSource(SAMPLE, fx.bbox).close(), (BagError,), ("/camera/depth",)),
        ("bag opened as an episode", lambda: record.open(fx.path), (RecordFormatError,), ("bag",)),
        ("empty folder as a bag", lambda: BagSource(_empty_dir(tmp), fx.bbox).close(), (BagError,), ("empty",)),
    ):
        try:
            fn()
        except Exception as e:  # noqa: BLE001
            kind, detail = classify_error(e, expected, *names)
        else:
            kind, detail = "silent", "accepted"
        yield Outcome("topics", name, kind, detail)


def _empty_dir(tmp: Path) -> Path:
    d = tmp / "empty"
    d.mkdir(exist_ok=True)
    return d


# -------------------------------------------------------------------------------------------------
# checkpoints


class _Payload:
    """Unpickling this object would create the marker file (if a loader ever ran pickled code)."""

    def __init__(self, marker: Path) -> None:
        self.marker = str(marker)

    def __reduce__(self) -> tuple[Any, tuple[Any, ...]]:
        return (exec, (f"open({self.marker!r}, 'w').write('pickled code ran')",))


def checkpoint_cases(tmp: Path, seed: int = 3, n_cuts: int = 6, n_flips: int = 8) -> Iterator[Outcome]:
    """Truncated, random, bit-flipped, wrongly structured and code-carrying checkpoints, each through
    load_checkpoint, read_metadata and load_model (and the viewer's scorer)."""
    import torch

    from acevis.core.model.checkpoint import (
        CheckpointError,
        load_checkpoint,
        load_model,
        read_metadata,
        save_checkpoint,
    )
    from acevis.core.model.config import ModelConfig
    from acevis.core.model.network import ACENBVModel

    torch.manual_seed(0)
    good = tmp / "good.pt"
    save_checkpoint(good, ACENBVModel(ModelConfig()), {"note": "fuzz"}, write_sidecar=False)
    ref = load_checkpoint(good)
    marker = tmp / "PWNED"
    files: list[tuple[str, Path]] = []
    rng = np.random.default_rng(seed)
    for name, data in variants(good.read_bytes(), seed, n_cuts, n_flips):
        files.append((name, _put(tmp / f"ck-{name.replace('@', '-')}.pt", data)))
    for n in (16, 4096):
        files.append((f"random {n} bytes", _put(tmp / f"rand{n}.pt", rng.bytes(n))))
    sd = {k: v.clone() for k, v in ref["state_dict"].items()}
    first = next(iter(sd))
    structures: dict[str, Any] = {
        "a list": [1, 2, 3],
        "dict without format": {"state_dict": sd},
        "wrong format": {**ref, "format": "not-acevis"},
        "wrong version": {**ref, "version": 999},
        "no state_dict": {k: v for k, v in ref.items() if k != "state_dict"},
        "bad config value": {**ref, "config": {**ref["config"], "grasp_blocks": -3}},
        "altered weights": {**ref, "state_dict": {**sd, first: sd[first] + 1.0}},
        "wrong shapes (hash updated)": _rehash(ref, {**sd, first: torch.zeros(3, 3)}),
        "bad calibration": {**ref, "calibration": {"method": "nonsense"}},
    }
    for name, obj in structures.items():
        p = tmp / f"struct-{len(files)}.pt"
        torch.save(obj, p)
        files.append((name, p))
    payloads = {
        "pickle payload in meta": {**ref, "meta": {"x": _Payload(marker)}},
        "pickle payload as the file": _Payload(marker),
        "pickle payload in state_dict": {**ref, "state_dict": {**sd, "evil": _Payload(marker)}},
    }
    for name, obj in payloads.items():
        p = tmp / f"payload-{len(files)}.pt"
        torch.save(obj, p)
        files.append((name, p))
    files.append(("plain pickle with payload", _put(tmp / "plain.pt", pickle.dumps(_Payload(marker)))))

    for name, p in files:
        for how, fn in (("load_checkpoint", load_checkpoint), ("read_metadata", read_metadata), ("load_model", load_model)):
            yield _checkpoint_outcome(f"{name} / {how}", p, lambda p=p, fn=fn: fn(p), ref, marker, CheckpointError)
        yield _scorer_outcome(f"{name} / viewer scorer", p, marker)


def _rehash(ref: dict[str, Any], sd: dict[str, Any]) -> dict[str, Any]:
    from acevis.core.model.checkpoint import state_sha256

    return {**ref, "state_dict": sd, "state_sha256": state_sha256(sd)}


def _put(p: Path, data: bytes) -> Path:
    p.write_bytes(data)
    return p


def _checkpoint_outcome(case: str, p: Path, fn: Callable[[], Any], ref: dict[str, Any], marker: Path,
                        err: type[BaseException]) -> Outcome:
    try:
        got = fn()
    except Exception as e:  # noqa: BLE001
        kind, detail = classify_error(e, (err,), p.name)
    else:
        kind, detail = ("intact" if _same_checkpoint(got, ref) else "silent"), "loaded"
    if marker.exists():
        marker.unlink()
        kind, detail = "code_exec", "the pickle payload ran"
    return Outcome("checkpoint", case, kind, detail)


def _same_checkpoint(got: Any, ref: dict[str, Any]) -> bool:
    import torch

    if isinstance(got, torch.nn.Module):
        want = ref["state_dict"]
        sd = got.state_dict()
        return set(sd) == set(want) and all(torch.equal(sd[k].cpu(), want[k]) for k in want)
    if isinstance(got, dict) and "state_dict" in got:
        return got.get("config") == ref["config"] and got.get("meta") == ref.get("meta") and \
            got.get("calibration") == ref.get("calibration") and \
            set(got["state_dict"]) == set(ref["state_dict"]) and \
            all(torch.equal(got["state_dict"][k], ref["state_dict"][k]) for k in ref["state_dict"])
    if isinstance(got, dict):  # read_metadata
        return got.get("config") == ref["config"] and got.get("meta") == ref.get("meta") and \
            got.get("calibration") == ref.get("calibration")
    return False


def _scorer_outcome(case: str, p: Path, marker: Path) -> Outcome:
    """The viewer must run without the model and say why in one note naming the file."""
    from acevis.viewer.scoring import default_scorers

    try:
        scorers, notes = default_scorers(p)
    except Exception as e:  # noqa: BLE001
        kind, detail = classify_error(e, (), p.name)
    else:
        model = [s for s in scorers if getattr(s, "name", "") == "ace-nbv"]
        note = next((n for n in notes if n.startswith("ace-nbv")), "")
        if model:
            kind, detail = "intact", "model loaded"
        else:
            kind, detail = ("error" if clear(note, p.name) else "unclear"), note[:300]
    if marker.exists():
        marker.unlink()
        kind, detail = "code_exec", "the pickle payload ran"
    return Outcome("checkpoint", case, kind, detail)


# -------------------------------------------------------------------------------------------------
# command line


def cli_argvs(tmp: Path, bag: Path, cut_bag: Path) -> list[tuple[str, list[str], str]]:
    """(case, argv, a word the error must contain) for bad command-line values."""
    afile = tmp / "afile"
    afile.write_text("keep me")
    out = str(tmp / "out")
    ev = ["eval", "--policies", "top-view", "--episodes", "1", "--workers", "0", "--out", str(tmp / "ev"),
          "--no-progress", "--source", "test_eval_fixtures:SlowPidSource"]
    run = ["run", "--out", out, "--quiet"]
    bbox = "0.46,-0.04,0.0,0.54,0.04,0.08"
    return [
        ("run --seed -3", [*run, "--seed", "-3"], "-3"),
        ("run --seed abc", [*run, "--seed", "abc"], "abc"),
        ("run --tsdf-resolution 0", [*run, "--tsdf-resolution", "0"], "tsdf_resolution"),
        ("run --t-max 0", [*run, "--t-max", "0"], "t_max"),
        ("run --q-min nan", [*run, "--q-min", "nan"], "q_min"),
        ("run --policy nope", [*run, "--policy", "nope"], "nope"),
        ("run --n-azimuth abc", [*run, "--n-azimuth", "abc"], "abc"),
        ("run --n-azimuth -2", [*run, "--n-azimuth", "-2"], "n_azimuth"),
        ("run --polar-deg 15,x", [*run, "--polar-deg", "15,x"], "15,x"),
        ("run --no-such-option", [*run, "--no-such-option"], "--no-such-option"),
        ("eval --policy-arg n_azimuth=abc", [*ev, "--policies", "breyer-ig", "--policy-arg", "n_azimuth=abc"],
         "n_azimuth"),
        ("eval --policy-arg no_such=1", [*ev, "--policy-arg", "no_such=1"], "no_such"),
        ("run --out FILE", ["run", "--out", str(afile), "--quiet"], "afile"),
        ("run --out FILE/below", ["run", "--out", str(afile / "below"), "--quiet"], "afile"),
        ("run --source nope", [*run, "--source", "nope"], "nope"),
        ("run --source bag:missing", [*run, "--source", f"bag:{tmp / 'missing.mcap'}"], "missing.mcap"),
        ("run --bbox 1,2,3", [*run, "--source", f"bag:{bag}", "--bbox", "1,2,3"], "1,2,3"),
        ("run --bbox a,b,c,d,e,f", [*run, "--source", f"bag:{bag}", "--bbox", "a,b,c,d,e,f"], "a,b,c,d,e,f"),
        ("run --bbox inverted", [*run, "--source", f"bag:{bag}", "--bbox", "1,1,1,0,0,0"], "bbox"),
        ("run cut bag without --allow-truncated", [*run, "--source", f"bag:{cut_bag}", "--bbox", bbox],
         "--allow-truncated"),
        ("run --depth-topic /nope", [*run, "--source", f"bag:{bag}", "--depth-topic", "/nope"], "/nope"),
        ("run --camera-frame nope", [*run, "--source", f"bag:{bag}", "--camera-frame", "nope_frame"], "nope_frame"),
        ("run --port 70000", [*run, "--view", "--port", "70000"], "70000"),
        ("eval --episodes 0", [*ev, "--episodes", "0"], "0"),
        ("eval --workers -1", [*ev, "--workers", "-1"], "-1"),
        ("eval --policies nope", [*ev, "--policies", "nope"], "nope"),
        ("eval --seed-base -3", [*ev, "--seed-base", "-3"], "-3"),
        ("eval --source nope:thing", [*ev, "--source", "nope:thing"], "nope"),
        ("eval --out FILE", [*ev, "--out", str(afile)], "afile"),
        ("view missing file", ["view", "--no-model", str(tmp / "missing.mcap")], "missing.mcap"),
        ("view a text file", ["view", "--no-model", str(afile)], "afile"),
        ("view --port -5", ["view", "--no-model", "--port", "-5", str(SAMPLE)], "-5"),
        ("view --port 70000", ["view", "--no-model", "--port", "70000", str(SAMPLE)], "70000"),
        ("view --token short", ["view", "--no-model", "--token", "abc", str(SAMPLE)], "--token"),
        ("view cut bag without --allow-truncated", ["view", "--no-model", str(cut_bag)], "--allow-truncated"),
        ("export-bag --seed -1", ["export-bag", "--seed", "-1", "--out", str(tmp / "eb.mcap")], "-1"),
        ("recover missing", ["recover", str(tmp / "missing")], "missing"),
        ("recover a text file", ["recover", str(afile)], "afile"),
        ("policies nope", ["policies", "nope"], "nope"),
        ("bench --only nope", ["bench", "--only", "nope"], "nope"),
        ("unknown command", ["nope"], "nope"),
    ]


def run_cli(argv: list[str]) -> tuple[int | None, str, BaseException | None]:
    """``acevis.cli.main(argv)`` in this process: (exit status, stderr, escaped exception)."""
    from acevis.cli import main

    err = io.StringIO()
    rc: int | None = None
    exc: BaseException | None = None
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            rc = main(argv)
        except SystemExit as e:  # argparse (status 2 after printing) or SystemExit("message")
            if isinstance(e.code, str):
                print(e.code, file=err)
                rc = 1
            else:
                rc = int(e.code or 0)
        except Exception as e:  # noqa: BLE001
            exc = e
            traceback.print_exc(file=err)
    return rc, err.getvalue(), exc


def cli_cases(tmp: Path) -> Iterator[Outcome]:
    """Each bad value must end with a non-zero status and a last stderr line that names it."""
    fx = make_bag(tmp, "zstd")
    data = fx.path.read_bytes()
    cut = _put(tmp / "cut-bag.mcap", data[: int(len(data) * 0.7)])
    cwd = Path.cwd()
    os.chdir(tmp)  # a case that wrongly ran would write its default out/ here, not in the tree
    try:
        for case, argv, word in cli_argvs(tmp, fx.path, cut):
            rc, err, exc = run_cli(argv)
            lines = [ln for ln in err.strip().splitlines() if ln.strip()]
            last = lines[-1] if lines else ""
            if exc is not None or "Traceback" in err:
                kind, detail = "traceback", (last or repr(exc))[:300]
            elif rc == 0:
                kind, detail = "silent", "accepted (exit status 0)"
            else:  # one line, or argparse's usage (which may wrap) followed by one "error:" line
                argparse_usage = lines[0].startswith("usage:") and ": error: " in last
                one = len(lines) == 1 or argparse_usage
                named = word.lower() in last.lower()
                kind = "error" if one and last.startswith("acevis") and named else "unclear"
                detail = last[:300]
            yield Outcome("cli", case, kind, detail)
    finally:
        os.chdir(cwd)


# -------------------------------------------------------------------------------------------------
# killed processes

_WRITER = """
import sys
sys.path.insert(0, {tests!r})
from record_fixtures import make_episode
from acevis.record.sinks import make_sinks
start, steps, end = make_episode(n_steps=4, width=160, height=120)
sinks = make_sinks({out!r}, threaded=False)
sinks.start(start)
for r in steps[:{k}]:
    sinks.step(r)
print("steps written", flush=True)
sys.stdin.read()
"""


def killed_run_cases(tmp: Path, kills: tuple[int, ...] = (1, 2, 3)) -> Iterator[Outcome]:
    """A run's two writers SIGKILLed after ``k`` of 4 steps, then ``acevis recover`` on the folder:
    the recovered MCAP must hold exactly steps 0..k-1 and the RRD must pass ``rerun rrd verify``."""
    import signal
    import subprocess
    import sys

    import acevis.record as record
    from acevis.record.recover import RecoverError, recover_file, targets
    from acevis.record.rrd_reader import verify_rrd

    for k in kills:
        out = tmp / f"killed{k}"
        proc = subprocess.Popen([sys.executable, "-c", _WRITER.format(tests=str(ROOT / "tests"), out=str(out), k=k)],
                                stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        try:
            assert proc.stdout is not None and proc.stdout.readline().strip() == "steps written"
            os.kill(proc.pid, signal.SIGKILL)
        finally:
            proc.wait(timeout=60)
        for f in targets(out):
            case = f"SIGKILL after {k} steps: {f.name}"
            try:
                rec = recover_file(f)
            except Exception as e:  # noqa: BLE001
                kind, detail = classify_error(e, (RecoverError,), f.name)
            else:
                assert rec.output is not None
                if f.suffix == ".mcap":
                    ep = record.open(rec.output)
                    ok = not ep.truncated and [s.step for s in ep.steps] == list(range(k))
                else:
                    ok = verify_rrd(rec.output).returncode == 0 and rec.steps == list(range(k))
                kind, detail = ("partial" if ok else "silent"), rec.summary()
            yield Outcome("killed", case, kind, detail)


def orphan_count(tmp: Path, workers: int = 2) -> tuple[int, int]:
    """SIGKILL ``acevis eval --workers N`` while its workers are busy: (workers seen, still alive after 15 s)."""
    import signal
    import subprocess
    import sys
    import time

    pids = tmp / "pids"
    pids.mkdir(exist_ok=True)
    env = dict(os.environ, ACEVIS_TEST_PID_DIR=str(pids),
               PYTHONPATH=os.pathsep.join([str(ROOT / "tests"), os.environ.get("PYTHONPATH", "")]))
    parent = subprocess.Popen([sys.executable, "-c", "from acevis.cli import entrypoint; entrypoint()", "eval",
                               "--policies", "top-view", "--episodes", "40", "--out", str(tmp / "ev-killed"),
                               "--source", "test_eval_fixtures:SlowPidSource", "--workers", str(workers),
                               "--no-progress"], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        t0 = time.time()
        while len(list(pids.iterdir())) < workers and time.time() - t0 < 120:
            time.sleep(0.1)
        seen = [int(p.name) for p in pids.iterdir()]
        parent.send_signal(signal.SIGKILL)
        parent.wait(10)
        t0 = time.time()
        while any(_alive(p) for p in seen) and time.time() - t0 < 15:
            time.sleep(0.2)
        return len(seen), sum(_alive(p) for p in seen)
    finally:
        if parent.poll() is None:
            parent.kill()


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie waiting to be reaped computes nothing
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except OSError:
        return False


GROUPS: dict[str, Callable[[Path], Iterator[Outcome]]] = {
    "mcap": lambda tmp: mcap_cases(tmp),
    "bag": bag_cases,
    "topics": topic_cases,
    "checkpoint": checkpoint_cases,
    "cli": cli_cases,
    "killed": killed_run_cases,
}
"""Group name -> cases (``mcap`` also yields the ``recover`` group); :func:`orphan_count` is separate."""
