"""Seeded, bounded hostile inputs (tests/fuzz_cases.py): cut-short and bit-flipped MCAP episodes
(read and recovered) and bags, wrong topics and frames, damaged, malformed and code-carrying
checkpoints, bad command-line values. Each must end in a clear one-line error or a load flagged
as partial that holds exactly a prefix of the real data: zero tracebacks, zero silent wrong loads,
zero pickled code run. scripts/fuzz_report.py counts the same cases into docs/results/reliability.md."""

from __future__ import annotations

from collections import Counter

import fuzz_cases as F
import pytest

pytestmark = pytest.mark.slow


def _check(outcomes: list[F.Outcome]) -> Counter[str]:
    bad = [f"{o.group} {o.case}: {o.kind}: {o.detail}" for o in outcomes if o.kind in F.BAD]
    assert not bad, "\n".join(bad)
    return Counter(o.kind for o in outcomes)


def test_mcap_episode_truncations_and_flips_and_their_recovery(tmp_path):
    outcomes = list(F.mcap_cases(tmp_path, n_cuts=6, n_flips=14))
    for group in ("mcap", "recover"):
        n = _check([o for o in outcomes if o.group == group])
        assert n["error"] >= 3 and n["partial"] >= 14, (group, n)  # the tiny cuts fail; the rest are flagged
    flips = [o for o in outcomes if o.group == "mcap" and o.case.startswith("flip")]
    assert all(o.kind == "partial" and ("corrupt near byte" in o.detail or "ends" in o.detail) for o in flips), flips


def test_bag_truncations_and_flips(tmp_path):
    outcomes = list(F.bag_cases(tmp_path))
    n = _check(outcomes)
    strict = [o for o in outcomes if "allow_truncated" not in o.case]
    assert all(o.kind in ("error", "intact") for o in strict), strict  # never a partial bag unless asked for
    assert n["partial"] >= 3 and n["error"] >= 10, n


def test_wrong_topics_and_frames_name_what_is_wrong(tmp_path):
    n = _check(list(F.topic_cases(tmp_path)))
    assert n == {"error": 9}, n


def test_checkpoints_never_load_wrong_and_never_run_pickled_code(tmp_path):
    outcomes = list(F.checkpoint_cases(tmp_path))
    assert not (tmp_path / "PWNED").exists()
    n = _check(outcomes)
    payload = [o for o in outcomes if "payload" in o.case]
    assert len(payload) == 16 and all(o.kind == "error" and "refused" in o.detail for o in payload), payload
    assert n["error"] >= 100, n


def test_bad_command_line_values_are_one_line_errors(tmp_path):
    outcomes = list(F.cli_cases(tmp_path))
    n = _check(outcomes)
    assert n["error"] == len(outcomes) >= 40, n
    assert (tmp_path / "afile").read_text() == "keep me" and not (tmp_path / "out" / "episode.mcap").exists()


def test_damaged_mcap_summaries_are_caught_and_recovered(tmp_path):
    outcomes = list(F.GROUPS["summary"](tmp_path))
    n = _check(outcomes)
    assert n["partial"] == len(outcomes) == 32, n


def test_damaged_rrd_frames_never_load_changed(tmp_path):
    n = _check(list(F.GROUPS["rrd"](tmp_path)))
    assert n["error"] + n["partial"] + n["intact"] == 20 and n["error"] >= 3, n


def test_damaged_episodes_csv_rows_are_named_never_counted(tmp_path):
    outcomes = list(F.GROUPS["episodes-csv"](tmp_path))
    n = _check(outcomes)
    assert n["error"] == len(outcomes) == 9, n
