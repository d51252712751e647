"""Checkpoint cases for tests/fuzz_cases.py: truncated, random, bit-flipped, wrongly structured and
code-carrying files through every loader (a payload would create a marker file)."""

from __future__ import annotations

import pickle
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
from fuzz_base import Outcome, _put, classify_error, clear, variants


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


