"""More hostile-input groups for tests/fuzz_cases.py: damaged MCAP summaries, damaged .rrd frames
(step digests), episodes.csv damage, and the option cases generated from every command's parser
(tests/test_fuzz_options.py)."""

from __future__ import annotations

import random
import struct
import warnings
from collections.abc import Iterator
from pathlib import Path

import numpy as np
from fuzz_base import SAMPLE, Outcome, classify_error


def summary_cases(tmp: Path, seed: int = 7, n: int = 16) -> Iterator[Outcome]:
    """One-bit flips inside the sample episode's summary section: read (must not be 'complete' or
    differ), then recovered (all steps back)."""
    import acevis.record as record
    from acevis.record.mcap_reader import FOOTER_BYTES
    from acevis.record.recover import RecoverError, recover_file
    from acevis.record.serialize import RecordFormatError

    data = SAMPLE.read_bytes()
    size = len(data)
    _, _, start, _, _ = struct.unpack("<BQQQI", data[size - 8 - FOOTER_BYTES: size - 8])
    orig = record.open(SAMPLE)
    rng = random.Random(seed)
    for i in range(n):
        b = bytearray(data)
        pos = rng.randrange(start, size - 8 - 4)
        b[pos] ^= 1 << rng.randrange(8)
        p = tmp / f"summary-{i}.mcap"
        p.write_bytes(bytes(b))
        name = f"flip@{pos}"
        try:
            ep = record.open(p)
        except Exception as e:  # noqa: BLE001 - classified
            kind, detail = classify_error(e, (RecordFormatError,), p.name)
        else:
            same = [s.step for s in ep.steps] == [s.step for s in orig.steps]
            kind = "partial" if (ep.corrupt and same) else "silent"
            detail = ep.problem
        yield Outcome("summary", name, kind, detail)
        try:
            rec = recover_file(p)
        except Exception as e:  # noqa: BLE001
            kind, detail = classify_error(e, (RecoverError,), p.name)
        else:
            ok = rec.status == "recovered" and rec.output is not None
            got = record.open(rec.output) if ok and rec.output is not None else None
            kind = "partial" if got is not None and got.complete and len(got.steps) == len(orig.steps) else "silent"
            detail = rec.summary()
            if rec.output is not None:
                rec.output.unlink()
        yield Outcome("summary-recover", name, kind, detail)
        p.unlink()


def rrd_cases(tmp: Path, seed: int = 11, n: int = 20) -> Iterator[Outcome]:
    """The sample episode logged by today's sink (step digests), one bit flipped per case, read with
    read_rrd: a clear error, damaged steps named (``partial``: the other steps equal the original),
    or nothing covered was hit (``intact``); a verified step whose depth differs is ``silent``."""
    import acevis.record as record
    from acevis.record.rerun_sink import RerunSink
    from acevis.record.rrd_reader import read_rrd
    from acevis.record.serialize import RecordFormatError

    ep = record.open(SAMPLE)
    good_path = tmp / "good.rrd"
    with RerunSink(good_path) as s:
        s.start(ep.start)
        for st in ep.steps:
            s.step(st)
        s.end(ep.end)
    good = read_rrd(good_path)
    depth_good = good.depth_images()
    data = good_path.read_bytes()
    rng = random.Random(seed)
    for i in range(n):
        b = bytearray(data)
        pos = rng.randrange(64, len(b))
        b[pos] ^= 1 << rng.randrange(8)
        p = tmp / f"flip-{i}.rrd"
        p.write_bytes(bytes(b))
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                c = read_rrd(p)
        except Exception as e:  # noqa: BLE001
            kind, detail = classify_error(e, (RecordFormatError,), p.name)
        else:
            depth = c.depth_images()
            same = all(np.array_equal(depth.get(s), depth_good[s]) for s in c.verified_steps)
            kind = "silent" if not same else ("partial" if c.damaged_steps else "intact")
            detail = f"damaged {sorted(c.damaged_steps)}, verified {c.verified_steps}"
        yield Outcome("rrd", f"flip@{pos}", kind, detail)
        p.unlink()


def episodes_csv_cases(tmp: Path) -> Iterator[Outcome]:
    """A published episodes.csv with a duplicated row, a foreign seed and policy, a cut row and bad
    values: each must be one line naming the line, never counted."""
    from acevis.eval.store import EpisodeStoreError, check_against_config, read_rows

    root = Path(__file__).resolve().parent.parent / "docs" / "results" / "table2"
    import json

    saved = json.loads((root / "config.json").read_text())
    lines = (root / "episodes.csv").read_text().splitlines()
    header = lines[0].split(",")

    def with_cell(row: str, col: str, value: str) -> str:
        import csv
        import io

        cells = next(csv.reader([row]))
        cells[header.index(col)] = value
        buf = io.StringIO()
        csv.writer(buf, lineterminator="").writerow(cells)
        return buf.getvalue()

    cases = {
        "duplicated row": lines + [lines[1]],
        "foreign seed": lines[:2] + [with_cell(lines[2], "seed", "7")],
        "foreign policy": lines[:2] + [with_cell(lines[2], "policy", "my-policy")],
        "cut row": lines[:2] + [",".join(lines[2].split(",")[:9])],
        "bad seed": lines[:2] + [with_cell(lines[2], "seed", "1e5")],
        "bad outcome": lines[:2] + [with_cell(lines[2], "outcome", "won")],
        "bad n_views": lines[:2] + [with_cell(lines[2], "n_views", "-1")],
        "bad number": lines[:2] + [with_cell(lines[2], "planning_time", "fast")],
        "success against outcome": lines[:2] + [with_cell(lines[2], "success", "1" if "failure" in lines[2] else "2")],
    }
    for name, ls in cases.items():
        p = tmp / "episodes.csv"
        p.write_text("\n".join(ls) + "\n")
        try:
            rows = read_rows(p)
            check_against_config(rows, p, saved)
        except Exception as e:  # noqa: BLE001
            kind, detail = classify_error(e, (EpisodeStoreError,), "line")
        else:
            kind, detail = "silent", f"{len(rows)} rows counted"
        yield Outcome("episodes-csv", name, kind, detail)


def option_cases(tmp: Path) -> Iterator[Outcome]:
    """The bad values generated from every command's config-class options, then from every number option a
    command adds itself (--workers, --seed, --port, ...; tests/test_fuzz_options.py)."""
    import argparse

    from test_fuzz_options import CASES

    from acevis.config import ConfigError

    for case, action, value in CASES:
        cls, field, _ = action.acevis_field
        try:
            if action.choices is not None:
                kind = "silent" if value in action.choices else "error"
                yield Outcome("options", case, kind, "argparse choices")
                continue
            parsed = action.type(value) if action.type else value
        except (argparse.ArgumentTypeError, ValueError, TypeError) as e:
            yield Outcome("options", case, "error" if str(e).strip() else "unclear", str(e)[:200])
            continue
        try:
            cls(**{field: parsed})
        except ConfigError as e:
            yield Outcome("options", case, "error" if field in str(e) else "unclear", str(e)[:200])
        except Exception as e:  # noqa: BLE001
            yield Outcome("options", case, "traceback", f"{type(e).__name__}: {e}"[:200])
        else:
            yield Outcome("options", case, "silent", f"{value!r} accepted")
    from test_fuzz_options import NUMERIC, NUMERIC_BAD

    for cmd, _argv, action in NUMERIC:  # the number options a command adds itself
        for value in NUMERIC_BAD:
            case = f"{cmd} {action.option_strings[0]} {value!r}"
            try:
                action.type(value)
            except (argparse.ArgumentTypeError, ValueError) as e:
                ok = "expected" in str(e) and "\n" not in str(e)
                yield Outcome("options", case, "error" if ok else "unclear", str(e)[:200])
            except Exception as e:  # noqa: BLE001
                yield Outcome("options", case, "traceback", f"{type(e).__name__}: {e}"[:200])
            else:
                yield Outcome("options", case, "silent", f"{value!r} accepted")
