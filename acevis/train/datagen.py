"""Ground-truth grasp data in SAPIEN for training the ACE-NBV model (``acevis datagen``).

What one scene becomes is :mod:`acevis.train.labeller`'s job; this module runs it over seeds:
scenes are grouped into shards of ``scenes_per_shard`` (one ``.npz`` each, see
:mod:`acevis.train.dataset`), finished shards are skipped on a rerun (resumable, also across
machines: a shard is a pure function of the config and its seeds), and the shards are spread over
worker processes (each owns one SAPIEN world) or a Ray cluster (``--ray ADDRESS``, the pool
:mod:`acevis.eval.pool` that ``acevis eval --ray`` uses).
"""

from __future__ import annotations

import json
import math
import os
import socket
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from acevis.train.datagen_config import DatagenConfig
from acevis.train.dataset import (
    SceneRecord,
    file_sha256,
    pack_scenes,
    shard_bytes,
    shard_paths,
    write_shard_bytes,
)
from acevis.train.labeller import SceneLabeller

DATAGEN_VERSION = 2
"""Bumped when the same config would label differently (a dataset mixes one version only)."""


# ---------------------------------------------------------------------------------------------- shards
def sim_source_hash() -> str:
    """SHA-256 of the acevis.sim sources (provenance of the labels: the trial protocol lives there)."""
    import hashlib

    import acevis.sim

    h = hashlib.sha256()
    for p in sorted(Path(acevis.sim.__file__).parent.glob("*.py")):
        h.update(p.name.encode())
        h.update(p.read_bytes())
    return h.hexdigest()


def shard_name(i: int) -> str:
    return f"shard_{i:05d}.npz"


def _shard_seeds(cfg: DatagenConfig, i: int) -> list[int]:
    first = i * cfg.scenes_per_shard
    return [cfg.seed + s for s in range(first, min(first + cfg.scenes_per_shard, cfg.scenes))]


def label_shard(lab: SceneLabeller, cfg: DatagenConfig, i: int) -> tuple[dict[str, Any], bytes]:
    """Label the scenes of shard ``i`` with ``lab``: ``(stats, shard file bytes)`` (empty bytes when
    no scene gave a record). Pure function of ``cfg`` and the shard's seeds."""
    lab.stats = {}
    t0 = time.perf_counter()
    records: list[SceneRecord] = []
    for seed in _shard_seeds(cfg, i):
        try:
            recs = lab.scene(seed)
        except Exception as e:  # a scene that cannot be built (e.g. no valid layout): skip it, say so
            lab._count("scenes_failed")
            recs = []
            print(f"datagen: scene {seed} skipped ({type(e).__name__}: {e})", flush=True)
        records.extend(recs)
        lab._count("scenes")
    meta = {"intrinsics": lab.target_intr.to_dict(), "observation_intrinsics": lab.intr.to_dict(), "resolution": 40,
            "size": 0.30, "source": "sapien", "datagen": asdict(cfg), "datagen_version": DATAGEN_VERSION,
            "seeds": _shard_seeds(cfg, i), "sim_source_sha256": sim_source_hash()}
    payload = shard_bytes(pack_scenes(records), meta) if records else b""
    samples = sum(len(r.samples) for r in records)
    stats = dict(lab.stats, shard=i, seconds=time.perf_counter() - t0, records=len(records), samples=samples,
                 pid=os.getpid(), host=socket.gethostname())
    return stats, payload


@dataclass
class DatagenSpec:
    """What a datagen worker needs (picklable): see :mod:`acevis.executors`."""

    cfg: DatagenConfig
    torch_threads: int = 1

    def make_worker(self) -> DatagenWorker:
        return DatagenWorker(self.cfg)


class DatagenWorker:
    """One SAPIEN world labelling shards: ``run(i)`` -> stats with the shard's bytes in ``payload``
    (the parent writes the file, so a Ray cluster's nodes need no shared disk)."""

    def __init__(self, cfg: DatagenConfig) -> None:
        self.cfg = cfg
        self.labeller = SceneLabeller(cfg)

    def run(self, i: int) -> dict[str, Any]:
        stats, payload = label_shard(self.labeller, self.cfg, int(i))
        return dict(stats, payload=payload)

    def close(self) -> None:
        self.labeller.close()


def write_manifest(out: Path, cfg: DatagenConfig, stats: dict[int, dict[str, Any]]) -> None:
    shards = []
    for p in shard_paths(out):
        i = int(p.stem.split("_")[1])
        st = stats.get(i) or {}
        shards.append({"file": p.name, "sha256": st.get("sha256") or file_sha256(p), "bytes": p.stat().st_size,
                       **{k: v for k, v in st.items() if k not in ("sha256", "bytes")}})
    man = {"config": asdict(cfg), "datagen_version": DATAGEN_VERSION, "shards": shards,
           "updated": time.strftime("%Y-%m-%d %H:%M:%S")}
    tmp = out / "manifest.json.tmp"
    tmp.write_text(json.dumps(man, indent=1))
    tmp.replace(out / "manifest.json")


def check_resume(out: Path, cfg: DatagenConfig) -> dict[int, dict[str, Any]]:
    """Stats of the shards already in ``out``; raises ValueError naming the settings when ``out``
    was generated with another config (only ``scenes`` may grow)."""
    if not (out / "manifest.json").is_file():
        return {}
    man = json.loads((out / "manifest.json").read_text())
    prev = man.get("config", {})
    keep = {k: v for k, v in asdict(cfg).items() if k != "scenes"}
    default = asdict(DatagenConfig())  # a setting newer than the manifest: it ran with the default
    diff = {k: (prev.get(k, default[k]), v) for k, v in keep.items() if prev.get(k, default[k]) != v}
    if man.get("datagen_version", 1) != DATAGEN_VERSION:
        diff["datagen_version"] = (man.get("datagen_version", 1), DATAGEN_VERSION)
    if diff:
        raise ValueError(f"datagen: {out} was generated with other settings {diff} (old, new); use another --out")
    return {int(s["file"].split("_")[1].split(".")[0]): s for s in man.get("shards", [])}


def run_datagen(cfg: DatagenConfig, out: str | Path, workers: int = 1, show_progress: bool = True,
                ray: str | None = None) -> dict[str, Any]:
    """Generate the missing shards of ``out`` (resumable); returns totals incl. labels per second.

    workers: local worker processes (0 = in this process); ray: a Ray address ('local', 'auto',
    'host:port') runs the shards on that cluster's actors instead (the executors of ``acevis eval``).
    """
    from tqdm import tqdm

    from acevis.executors import InlineExecutor, ProcessExecutor, RayExecutor

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    stats: dict[int, dict[str, Any]] = check_resume(out, cfg)
    n_shards = math.ceil(cfg.scenes / cfg.scenes_per_shard)
    done = {int(p.stem.split("_")[1]) for p in shard_paths(out)}
    todo = [i for i in range(n_shards) if i not in done]
    t0 = time.perf_counter()
    n_scenes = sum(len(_shard_seeds(cfg, i)) for i in todo)
    bar = tqdm(total=n_scenes, desc="datagen scenes", unit="scene", disable=not show_progress, dynamic_ncols=True)
    spec = DatagenSpec(cfg)
    if ray:
        ex: Any = RayExecutor(spec, workers or None, ray)
    elif workers <= 0:
        ex = InlineExecutor(spec)
    else:
        ex = ProcessExecutor(spec, min(workers, max(1, len(todo))))
    labels = 0
    new: list[dict[str, Any]] = []
    try:
        for i, st in ex.run(todo):
            payload = st.pop("payload", b"")
            if payload:
                st["sha256"] = write_shard_bytes(out / shard_name(int(i)), payload)
            stats[int(i)] = st
            new.append(st)
            write_manifest(out, cfg, stats)
            labels += int(st.get("labels", 0))
            bar.update(int(st.get("scenes", 0)))
            bar.set_postfix(labels=labels, per_s=f"{labels / max(time.perf_counter() - t0, 1e-9):.1f}")
    except BaseException:
        ex.close(cancel=True)
        raise
    else:
        ex.close()
    finally:
        bar.close()
    wall = time.perf_counter() - t0
    tot: dict[str, Any] = {k: sum(int(s.get(k, 0)) for s in new)
                           for k in ("labels", "positives", "physics_trials", "scenes", "samples")}
    tot.update(seconds=wall, labels_per_s=tot["labels"] / wall if wall else 0.0,
               physics_trials_per_s=tot["physics_trials"] / wall if wall else 0.0, shards_written=len(new),
               shards_skipped=len(done & set(range(n_shards))))
    reasons: dict[str, int] = {}
    for s in new:
        for k, v in s.items():
            if k.startswith("reason_") or k.startswith("angles_"):
                reasons[k] = reasons.get(k, 0) + int(v)
    tot["detail"] = reasons
    write_manifest(out, cfg, stats)
    return tot
