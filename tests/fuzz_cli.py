"""Command-line cases for tests/fuzz_cases.py: bad values through :func:`acevis.cli.main` in this
process; each must exit non-zero with a last stderr line that names the value."""

from __future__ import annotations

import contextlib
import io
import os
import traceback
from collections.abc import Iterator
from pathlib import Path

from fuzz_base import SAMPLE, Outcome, _put, make_bag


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


