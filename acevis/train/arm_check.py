"""The arm against the floating hand: do the grasps the labeller's floating hand lifts the target
with also succeed when the Panda arm executes them? (the work of ``acevis scenes arm-check``).

Per instance (what ``acevis eval`` gets for the seed), :class:`acevis.train.oracle.GraspOracle`
tries grasps from rings of approach tilt (0, 15, 30, 45, 60 deg from straight down) with the
floating hand; of each ring's successful ones, up to ``per_ring`` (drawn at random) are then
executed by the arm (:class:`acevis.sim.execute.ArmGraspExecutor`, the evaluation's execution) from
the very same settled state. The gap between the two names what the arm loses: unreachable poses
(``ik_unreachable``), the arm's links touching the clutter at the pre-grasp, closing on nothing or
letting go on the way up.

The model leg, per ring: the ACE network's best reachable grasp seen from one view of that ring
(a random azimuth; its TSDF fuses the instance's initial view and that view, rendered at the
evaluation's 640x480 with its depth noise; the oracle leg renders at 160x120 as ``acevis scenes check``), tried with the floating hand and executed with the arm from the same state. So each
tilt shows the whole chain: a grasp exists (oracle) -> the model's top-1 is one (hand) -> the arm
executes it (arm).

``OUT/arm_check.csv`` holds one row per instance and ring (``tried`` grasp centres, ``hand_ok`` of
them lifted by the floating hand, ``arm_n`` executed by the arm, ``arm_ok`` lifted, ``reasons``
the arm's outcome of each, ``;``-joined; ``model_q`` the model's best quality (empty if it had no
reachable grasp), ``model_hand`` / ``model_arm`` 1 where the hand / the arm lifted the target with
it, ``model_reason`` the arm's outcome); a rerun skips the seeds already there.
``OUT/arm_check.md`` is the per-tilt table rendered from it.

Another checkpoint against the same instances: ``checkpoint`` names the network of the model leg,
and ``oracle_from`` (a folder checked before, with the same scenes and settings) copies the oracle and
arm-of-the-hand columns of each seed and ring from there and runs only the model leg, with the same
view and generator draws as that run (so the shipped model re-checked this way reproduces the
folder's model columns, and a new model is compared on the very same views).
"""

from __future__ import annotations

import json
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from acevis.sim.floating import ApproachContact

ARM_CHECK_POLAR_DEG: tuple[float, ...] = (0.0, 15.0, 30.0, 45.0, 60.0)
"""Approach tilts checked (degrees from straight down): the candidate views reach 60 deg."""
ARM_CHECK_SEED_BASE = 3_000_000
"""Default first seed: outside every evaluation's seeds (acevis eval starts at 1,000,000)."""
EVAL_WIDTH, EVAL_HEIGHT = 640, 480
"""The model leg's renders: the evaluation camera's resolution."""
COLUMNS = ["seed", "family", "ring", "tried", "hand_ok", "arm_n", "arm_ok", "reasons", "model_q", "model_hand",
           "model_arm", "model_reason"]


@dataclass
class ArmCheckSpec:
    """What an arm-check worker needs (picklable, :mod:`acevis.executors`)."""

    scenes: str = "packed"
    lift_height: float = 0.10
    per_ring: int = 3
    width: int = 160
    height: int = 120
    torch_threads: int = 1
    hand_approach: ApproachContact = "fail"
    """The floating hand's rule for a contact on the way in (:class:`acevis.sim.floating.TrialTiming`
    ``approach_contact``): 'fail' as the datagen labels, 'push' as the arm."""
    checkpoint: str | None = None
    """The model leg's network (None: the shipped ``ace_nbv.pt``)."""
    oracle_from: str | None = None
    """A folder checked before whose oracle and arm-of-the-hand columns are reused (model leg only)."""
    clear_pregrasp: bool = False
    """The model leg keeps only grasps whose pre-grasp arm is clear of the fused map
    (``LoopConfig.clear_pregrasp``), as well as reachable ones."""

    def make_worker(self) -> ArmVsHand:
        from acevis.sim.config import SimConfig

        oracle_rows = None
        if self.oracle_from is not None:
            oracle_rows = {(int(r["seed"]), float(r["ring"])): r
                           for r in read_arm_rows(Path(self.oracle_from) / "arm_check.csv")}
        return ArmVsHand(SimConfig(width=self.width, height=self.height, scenes=self.scenes,
                                   lift_height=self.lift_height), per_ring=self.per_ring,
                         hand_approach=self.hand_approach, checkpoint=self.checkpoint, oracle_rows=oracle_rows,
                         clear_pregrasp=self.clear_pregrasp)


class ArmVsHand:
    """One SAPIEN source: ``run(seed)`` -> the instance's rows (one per ring, see module docstring)."""

    def __init__(self, sim: Any = None, per_ring: int = 3, polar_deg: tuple[float, ...] = ARM_CHECK_POLAR_DEG,
                 source: Any = None, n_azimuth: int = 8, hand_approach: ApproachContact = "fail",
                 checkpoint: str | Path | None = None,
                 oracle_rows: dict[tuple[int, float], dict[str, str]] | None = None,
                 clear_pregrasp: bool = False) -> None:
        """``sim``: a SimConfig (a source of its own) or ``source``: an open SimSource (not closed here);
        ``hand_approach``: the floating hand's rule for a contact on the way in ('fail' or 'push');
        ``checkpoint``: the model leg's network (None: the shipped one); ``oracle_rows``: rows of an
        earlier check by (seed, ring) whose oracle columns are reused (only the model leg runs);
        ``clear_pregrasp``: the model leg also drops grasps whose pre-grasp arm meets the fused map."""
        from acevis.train.oracle import GraspOracle

        self.oracle = GraspOracle(sim, polar_deg=polar_deg, n_azimuth=n_azimuth, source=source,
                                  approach_contact=hand_approach)
        self.hand_approach = hand_approach
        self.per_ring = int(per_ring)
        self.polar_deg = tuple(float(p) for p in polar_deg)
        self.checkpoint = checkpoint
        self.oracle_rows = oracle_rows
        self.clear_pregrasp = bool(clear_pregrasp)
        self._detector: Any = None

    def _model_grasp(self, setup: Any, ring: float, rng: np.random.Generator) -> Any:
        """The ACE network's best reachable grasp from one view of ``ring`` (see module docstring), or None."""
        import torch

        from acevis.core.geometry import task_frame_for_bbox
        from acevis.core.loop import drop_unreachable
        from acevis.core.tsdf import TSDFVolume
        from acevis.core.views import view_direction
        from acevis.train.oracle import ring_views

        if self._detector is None:
            from acevis.core.imagine import ModelGraspDetector

            self._detector = ModelGraspDetector(checkpoint=self.checkpoint)
        source = self.oracle.source
        world = source.world
        bbox = setup.target_bbox
        T = ring_views(bbox.center, ring, 1, self.oracle.distance, float(rng.uniform(0, 2 * np.pi)))[0]
        from acevis.core.geometry import CameraIntrinsics

        cfg = source.config
        intr = CameraIntrinsics.from_fov(EVAL_WIDTH, EVAL_HEIGHT, cfg.fov_y_deg)
        vol = TSDFVolume(task_frame_for_bbox(bbox))
        for Tc in (setup.T_world_cam0, T):
            vol.integrate(world.render_depth(Tc, intr, noise=True), intr, Tc)
        gen = torch.Generator().manual_seed(int(rng.integers(2**62)))
        grasps = self._detector.detect(vol, bbox, view_direction(T), gen)
        if self.clear_pregrasp:
            from acevis.core.clearance import arm_clear

            grasps, _ = drop_unreachable(grasps, lambda g: arm_clear(vol, source.pregrasp_points(g)))
        else:
            grasps, _ = drop_unreachable(grasps, source.grasp_reachable)
        return grasps.best() if len(grasps) else None

    def run(self, seed: int) -> list[dict[str, Any]]:
        from acevis.core.records import GraspOutcome

        if self.oracle_rows is not None:
            return self._run_model_only(int(seed))
        lab = self.oracle.label(int(seed))
        source = self.oracle.source
        setup = source.reset(int(seed))  # the labeller took the arm out of the physics scene: a new one
        if setup.info["target"] != lab.target:
            raise RuntimeError(f"arm check seed {seed}: the second reset chose target {setup.info['target']}, "
                               f"the first {lab.target} (the instance is not deterministic)")
        world = source.world
        hand, state, rng = self._settled(int(seed))
        rows = []
        for ring in self.polar_deg:
            grasps = lab.successes(ring)
            picks: list[int] = (rng.choice(len(grasps), size=min(self.per_ring, len(grasps)), replace=False).tolist()
                                if len(grasps) else [])
            reasons = []
            for i in picks:
                world.restore_state(state)
                res = source.executor.execute(grasps[int(i)], lab.target)
                reasons.append("success" if res.outcome is GraspOutcome.SUCCESS else str(res.info.get("reason", "failure")))
            world.restore_state(state)
            row: dict[str, Any] = {"seed": int(seed), "family": lab.result.family, "ring": f"{ring:g}",
                                   "tried": lab.result.tried.get(ring, 0), "hand_ok": lab.result.succeeded.get(ring, 0),
                                   "arm_n": len(reasons), "arm_ok": reasons.count("success"), "reasons": ";".join(reasons),
                                   "model_q": "", "model_hand": "", "model_arm": "", "model_reason": ""}
            row.update(self._model_leg(setup, ring, rng, hand, state, lab.target))
            rows.append(row)
        return rows

    def _model_leg(self, setup: Any, ring: float, rng: np.random.Generator, hand: Any, state: Any,
                   target: str) -> dict[str, Any]:
        """The model columns of one ring: its best grasp tried by the hand, then the arm (state restored)."""
        from acevis.core.grasp import GraspSet
        from acevis.core.records import GraspOutcome

        world, executor = self.oracle.source.world, self.oracle.source.executor
        best = self._model_grasp(setup, ring, rng)
        world.restore_state(state)
        if best is None:
            return {}
        trial = hand.run(GraspSet(best.center[None], best.pose[None, :3, :3], np.array([best.width]),
                                  np.array([best.quality])), target)
        world.restore_state(state)
        res = executor.execute(best, target)
        world.restore_state(state)
        ok = res.outcome is GraspOutcome.SUCCESS
        return {"model_q": f"{best.quality:.4f}", "model_hand": int(trial.success[0]), "model_arm": int(ok),
                "model_reason": "success" if ok else str(res.info.get("reason", "failure"))}

    def _settled(self, seed: int) -> tuple[Any, bytes, np.random.Generator]:
        """After the source's reset of ``seed``: the floating hand (in the scene), the saved physics state
        every trial starts from, and the instance's random draws."""
        from acevis.sim.floating import FloatingHandTrials, TrialTiming

        world = self.oracle.source.world
        hand = FloatingHandTrials(world, TrialTiming(approach_contact=self.hand_approach))
        hand.hand  # noqa: B018 (the floating hand joins the scene before its state is saved: unpack needs the same bodies)
        return hand, world.save_state(), np.random.default_rng(np.random.SeedSequence([seed, 0xA53]))

    def _run_model_only(self, seed: int) -> list[dict[str, Any]]:
        """``run`` with the oracle columns copied from ``oracle_rows`` and the same random draws."""
        assert self.oracle_rows is not None
        setup = self.oracle.source.reset(seed)
        hand, state, rng = self._settled(seed)
        rows = []
        for ring in self.polar_deg:
            old = self.oracle_rows.get((seed, ring))
            if old is None:
                raise ValueError(f"arm check: seed {seed} ring {ring:g} deg is not in the --oracle-from folder's arm_check.csv")
            n_ok = int(old["hand_ok"])
            if n_ok:  # the draw run() makes for the arm's picks, so the model's view is the same
                rng.choice(n_ok, size=min(self.per_ring, n_ok), replace=False)
            row: dict[str, Any] = {c: old[c] for c in COLUMNS[:8]}
            row.update(model_q="", model_hand="", model_arm="", model_reason="")
            row.update(self._model_leg(setup, ring, rng, hand, state, str(setup.info["target"])))
            rows.append(row)
        return rows

    def close(self) -> None:
        self.oracle.close()


def read_arm_rows(path: Path) -> list[dict[str, str]]:
    """The complete rows of an arm_check.csv (a torn last line is ignored)."""
    from acevis.train.oracle_run import read_oracle_rows

    return read_oracle_rows(path)


def run_arm_check(spec: ArmCheckSpec, seeds: list[int], out: Path, workers: int = 2, progress: bool = True) -> None:
    """Check every seed of ``seeds`` not yet in ``out/arm_check.csv`` (appended as instances finish)."""
    from acevis.train.oracle_run import append_rows

    meta: dict[str, Any] = {"scenes": spec.scenes, "lift_height": spec.lift_height, "per_ring": spec.per_ring,
                            "polar_deg": list(ARM_CHECK_POLAR_DEG)}
    if spec.hand_approach != "fail":  # folders checked before the option existed ran with 'fail'
        meta["hand_approach"] = spec.hand_approach
    if spec.clear_pregrasp:
        meta["clear_pregrasp"] = True
    if spec.checkpoint is not None:
        from acevis.core.model.checkpoint import checkpoint_hash

        meta["checkpoint"] = Path(spec.checkpoint).as_posix()
        meta["checkpoint_sha256"] = checkpoint_hash(spec.checkpoint)
    if spec.oracle_from is not None:
        src = Path(spec.oracle_from)
        old = json.loads((src / "arm_check.json").read_text()) if (src / "arm_check.json").exists() else None
        if old is None:
            raise ValueError(f"--oracle-from {src}: no arm_check.json there (not an arm-check folder)")
        for key in ("scenes", "lift_height", "per_ring", "polar_deg"):
            if old.get(key) != meta[key]:
                raise ValueError(f"--oracle-from {src}: its {key} is {old.get(key)!r}, this check's {meta[key]!r}")
        if old.get("hand_approach", "fail") != spec.hand_approach:
            raise ValueError(f"--oracle-from {src}: its hand_approach is {old.get('hand_approach', 'fail')!r}, "
                             f"this check's {spec.hand_approach!r}")
        have = {int(r["seed"]) for r in read_arm_rows(src / "arm_check.csv")}
        missing = sorted(set(int(s) for s in seeds) - have)
        if missing:
            raise ValueError(f"--oracle-from {src}: {len(missing)} of the seeds are not there (first {missing[0]}); "
                             f"check --episodes/--seed-base")
        meta["oracle_from"] = src.as_posix()
    append_rows(spec, seeds, Path(out), "arm_check", COLUMNS, meta, workers, progress, desc="arm check instances")


@dataclass(frozen=True)
class TiltRow:
    """One ring of the report: ``instances`` checked, ``with_grasp`` of them where the floating hand
    lifted the target from this tilt; ``arm_n`` of those grasps executed by the arm, ``arm_ok`` lifted;
    the arm's failure ``reasons``."""

    ring: float
    instances: int
    with_grasp: int
    hand_ok: int
    tried: int
    arm_n: int
    arm_ok: int
    reasons: Counter[str]
    model_n: int = 0
    """Instances where the model had a reachable grasp from this tilt's view ..."""
    model_hand: int = 0
    """... how many of them the floating hand lifted the target with ..."""
    model_arm: int = 0
    """... and the arm."""
    model_q: float = float("nan")
    """The model's mean best quality over ``model_n``."""
    model_reasons: Counter[str] = field(default_factory=Counter)


def tilt_rows(rows: list[dict[str, str]]) -> list[TiltRow]:
    """Per ring present in ``rows`` (of an arm_check.csv), by tilt."""
    out = []
    for ring in sorted({float(r["ring"]) for r in rows}):
        rr = [r for r in rows if float(r["ring"]) == ring]
        reasons: Counter[str] = Counter(x for r in rr for x in r["reasons"].split(";") if x and x != "success")
        mm = [r for r in rr if r.get("model_q")]
        out.append(TiltRow(ring, len(rr), sum(int(r["hand_ok"]) > 0 for r in rr), sum(int(r["hand_ok"]) for r in rr),
                           sum(int(r["tried"]) for r in rr), sum(int(r["arm_n"]) for r in rr),
                           sum(int(r["arm_ok"]) for r in rr), reasons, len(mm), sum(int(r["model_hand"]) for r in mm),
                           sum(int(r["model_arm"]) for r in mm),
                           float(np.mean([float(r["model_q"]) for r in mm])) if mm else float("nan"),
                           Counter(r["model_reason"] for r in mm if r["model_reason"] != "success")))
    return out


def arm_check_report(rows: list[dict[str, str]], command: str = "") -> str:
    """The markdown of ``OUT/arm_check.md`` for ``rows`` of an arm_check.csv."""
    from acevis.eval.metrics import wilson

    seeds = {r["seed"] for r in rows}
    lines = [f"# The arm against the floating hand ({len(seeds)} instances)\n",
             "Per approach tilt: the share of instances where the labeller's floating hand lifted the target "
             "from that ring (the physics oracle), and of those successful grasps, how many the Panda arm "
             "lifts when it executes the same grasp from the same settled state (the evaluation's execution). "
             "Wilson 95 % intervals.\n"]
    if command:
        lines += [f"    {command}\n"]
    lines += ["## The same grasps: floating hand, then arm\n",
              "| tilt (deg) | instances | a hand grasp exists (oracle) | hand grasps (of centres tried) | arm executed | "
              "arm lifts the target | the arm's failures |", "|---:|---:|---:|---:|---:|---:|---|"]
    tilts = tilt_rows(rows)
    for t in tilts:
        e, a = wilson(t.with_grasp, t.instances), wilson(t.arm_ok, t.arm_n)
        lines.append(f"| {t.ring:g} | {t.instances} | {_pct(e)} | {t.hand_ok} ({t.tried}) | {t.arm_n} | "
                     f"{_pct(a) if t.arm_n else '-'} | {_why(t.reasons)} |")
    lines += ["\n## The model's best grasp from a view of that tilt\n",
              "Per instance, the ACE network's best reachable grasp from one view of the ring (TSDF of the initial "
              "view and that view); success counted over all instances (no reachable grasp counts as a miss), "
              "beside the oracle.\n",
              "| tilt (deg) | instances | oracle | model had a grasp | its mean quality | hand lifts with it | "
              "arm lifts with it | arm - oracle (points) | the arm's failures |",
              "|---:|---:|---:|---:|---:|---:|---:|---:|---|"]
    for t in tilts:
        e, h, a = wilson(t.with_grasp, t.instances), wilson(t.model_hand, t.instances), wilson(t.model_arm, t.instances)
        lines.append(f"| {t.ring:g} | {t.instances} | {_pct(e)} | {t.model_n} | {t.model_q:.3f} | {_pct(h)} | {_pct(a)} | "
                     f"{100 * (a.value - e.value):+.1f} | {_why(t.model_reasons)} |")
    return "\n".join(lines) + "\n"


@dataclass(frozen=True)
class PairedTilt:
    """One ring of two model legs on the same instances and views: ``n`` instances, ``a_ok`` / ``b_ok``
    lifted by the arm with each model's grasp, ``only_a`` / ``only_b`` the discordant pairs, ``p`` the
    exact McNemar p-value."""

    ring: float
    n: int
    a_ok: int
    b_ok: int
    only_a: int
    only_b: int
    p: float


def paired_tilts(a_rows: list[dict[str, str]], b_rows: list[dict[str, str]]) -> list[PairedTilt]:
    """Per ring, the arm's success with model A's grasp against model B's on the (seed, ring) pairs both
    folders hold (no reachable grasp counts as a miss, as in the report)."""
    from acevis.eval.metrics import mcnemar_exact

    def ok(r: dict[str, str]) -> bool:
        return bool(r.get("model_q")) and r.get("model_arm") == "1"

    a = {(r["seed"], float(r["ring"])): ok(r) for r in a_rows}
    b = {(r["seed"], float(r["ring"])): ok(r) for r in b_rows}
    out = []
    for ring in sorted({k[1] for k in a.keys() & b.keys()}):
        keys = [k for k in a.keys() & b.keys() if k[1] == ring]
        only_a = sum(a[k] and not b[k] for k in keys)
        only_b = sum(b[k] and not a[k] for k in keys)
        out.append(PairedTilt(ring, len(keys), sum(a[k] for k in keys), sum(b[k] for k in keys), only_a, only_b,
                              mcnemar_exact(only_a, only_b)))
    return out


def paired_report(a_rows: list[dict[str, str]], b_rows: list[dict[str, str]], a_name: str, b_name: str) -> str:
    """The markdown section comparing two model legs per tilt (:func:`paired_tilts`)."""
    lines = [f"## The model's best grasp, {a_name} against {b_name} (paired: the same instances and views)\n",
             f"| tilt (deg) | instances | {a_name}: arm lifts | {b_name}: arm lifts | difference (points) | "
             f"only {a_name} / only {b_name} | exact McNemar p |", "|---:|---:|---:|---:|---:|---:|---:|"]
    from acevis.eval.metrics import mcnemar_exact

    tilts = paired_tilts(a_rows, b_rows)
    n, a_ok, b_ok = sum(t.n for t in tilts), sum(t.a_ok for t in tilts), sum(t.b_ok for t in tilts)
    only_a, only_b = sum(t.only_a for t in tilts), sum(t.only_b for t in tilts)
    for label, t in [(f"{t.ring:g}", t) for t in tilts] + (
            [("all", PairedTilt(float("nan"), n, a_ok, b_ok, only_a, only_b, mcnemar_exact(only_a, only_b)))] if n else []):
        lines.append(f"| {label} | {t.n} | {100 * t.a_ok / t.n:.1f} % | {100 * t.b_ok / t.n:.1f} % | "
                     f"{100 * (t.a_ok - t.b_ok) / t.n:+.1f} | {t.only_a} / {t.only_b} | {t.p:.2g} |")
    return "\n".join(lines) + "\n"


def _pct(w: Any) -> str:
    return f"{100 * w.value:.1f} % [{100 * w.lo:.1f}, {100 * w.hi:.1f}]"


def _why(reasons: Counter[str]) -> str:
    return ", ".join(f"{k} {v}" for k, v in reasons.most_common()) or "-"


def check_command(out: Path) -> str:
    """The ``acevis scenes arm-check`` command that reproduces ``out`` (its settings from
    ``out/arm_check.json``, its seeds from the CSV)."""
    meta = json.loads((Path(out) / "arm_check.json").read_text())
    seeds = sorted({int(r["seed"]) for r in read_arm_rows(Path(out) / "arm_check.csv")})
    first, n = (seeds[0], len(seeds)) if seeds else (ARM_CHECK_SEED_BASE, 0)
    return (f"acevis scenes arm-check --scenes {meta['scenes']} --episodes {n} --seed-base {first} "
            f"--lift-height {meta['lift_height']:g} --per-ring {meta['per_ring']}"
            + (f" --hand-approach {meta['hand_approach']}" if meta.get("hand_approach", "fail") != "fail" else "")
            + (f" --checkpoint {meta['checkpoint']}" if meta.get("checkpoint") else "")
            + (" --clear-pregrasp" if meta.get("clear_pregrasp") else "")
            + (f" --oracle-from {meta['oracle_from']}" if meta.get("oracle_from") else "")
            + f" --out {Path(out).as_posix()}")


def write_arm_check_report(out: Path) -> Path:
    """``out/arm_check.md`` from ``out/arm_check.csv`` (and the command from its settings); returns its path."""
    md = Path(out) / "arm_check.md"
    rows = read_arm_rows(Path(out) / "arm_check.csv")
    text = arm_check_report(rows, check_command(out))
    meta = json.loads((Path(out) / "arm_check.json").read_text())
    if meta.get("oracle_from"):  # the model it is compared with ran on the same views
        src = Path(meta["oracle_from"])
        text += "\n" + paired_report(rows, read_arm_rows(src / "arm_check.csv"),
                                      Path(meta.get("checkpoint") or "shipped").stem, f"{src.name}'s model")
    md.write_text(text)
    return md


__all__ = ["ARM_CHECK_POLAR_DEG", "ARM_CHECK_SEED_BASE", "COLUMNS", "ArmCheckSpec", "ArmVsHand", "PairedTilt", "TiltRow",
           "arm_check_report", "check_command", "paired_report", "paired_tilts", "read_arm_rows", "run_arm_check",
           "tilt_rows", "write_arm_check_report"]
