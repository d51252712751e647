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
variants), ``bag`` (a small ROS 2 bag), ``topics`` (wrong topics/frames), ``checkpoint``
(tests/fuzz_checkpoints.py), ``cli`` (bad command-line values, in-process through
:func:`acevis.cli.main`: tests/fuzz_cli.py) and ``killed`` (writers SIGKILLed mid-episode, then
recovered); :func:`orphan_count` kills an evaluation and counts the workers left. Shared pieces are
in tests/fuzz_base.py.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
from fuzz_base import (
    BAD,
    KINDS,
    ROOT,
    SAMPLE,
    Outcome,
    _bag_matches,
    classify_error,
    make_bag,
    variants,
)
from fuzz_checkpoints import checkpoint_cases
from fuzz_cli import cli_cases
from fuzz_more import episodes_csv_cases, option_cases, rrd_cases, summary_cases

__all__ = ["BAD", "GROUPS", "KINDS", "Outcome", "orphan_count"]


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


def bag_cases(tmp: Path, seed: int = 14, n_cuts: int = 6, n_flips: int = 14) -> Iterator[Outcome]:
    """A bag cut short and bit-flipped, opened as a BagSource strictly and with allow_truncated."""
    from acevis.bag.source import BagError, BagSource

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
    from acevis.bag.source import BagError, BagSource
    from acevis.bag.writer import BagTopics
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
    "options": option_cases,
    "summary": summary_cases,
    "rrd": rrd_cases,
    "episodes-csv": episodes_csv_cases,
    "killed": killed_run_cases,
}
"""Group name -> cases (``mcap`` also yields the ``recover`` group); :func:`orphan_count` is separate."""


def _empty_dir(tmp: Path) -> Path:
    d = tmp / "empty"
    d.mkdir(exist_ok=True)
    return d
