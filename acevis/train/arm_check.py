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

``view_oracle`` (``--view-oracle``) asks the oracle's question of the very view the model was given:
the ring's oracle counts a grasp from any of its 8 azimuths, the model sees one. After the rings, the
labeller tries each ring's model view with the ring's whole budget (8 x 16 centres, fresh in-plane
angles each time; its own random stream, so every other column is the run's without it):
``view_tried`` centres, ``view_ok`` lifted.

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
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from acevis.sim.floating import ApproachContact

ARM_CHECK_POLAR_DEG: tuple[float, ...] = (0.0, 15.0, 30.0, 45.0, 60.0)
"""Approach tilts checked (degrees from straight down): the candidate views reach 60 deg."""
ARM_CHECK_SEED_BASE = 3_000_000
"""Default first seed: outside every evaluation's seeds (acevis eval starts at 1,000,000)."""
ViewChoice = Literal["random", "imagined"]
"""How the model leg's view of a ring is chosen: one random azimuth, or the best of the ring's
azimuths by the network's imagined grasp quality from the initial view (ACE-NBV's choice)."""
EVAL_WIDTH, EVAL_HEIGHT = 640, 480
"""The model leg's renders: the evaluation camera's resolution."""
COLUMNS = ["seed", "family", "ring", "tried", "hand_ok", "arm_n", "arm_ok", "reasons", "model_q", "model_hand",
           "model_arm", "model_reason"]
VIEW_COLUMNS = ["view_tried", "view_ok"]
"""With ``view_oracle``: the floating hand's grasp centres tried from the model's own view, and how many lifted."""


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
    view_oracle: bool = False
    """Also the oracle of the model's own view: the labeller's stages on that one view with a ring's
    trial budget (``VIEW_COLUMNS``)."""
    view_copies: int = 8
    """How many times the view oracle tries the model's view (16 fresh centres each; 8: a ring's budget)."""
    view_choice: ViewChoice = "random"
    """The model leg's view of each ring (:data:`ViewChoice`)."""

    def make_worker(self) -> ArmVsHand:
        from acevis.sim.config import SimConfig

        oracle_rows = None
        if self.oracle_from is not None:
            oracle_rows = {(int(r["seed"]), float(r["ring"])): r
                           for r in read_arm_rows(Path(self.oracle_from) / "arm_check.csv")}
        return ArmVsHand(SimConfig(width=self.width, height=self.height, scenes=self.scenes,
                                   lift_height=self.lift_height), per_ring=self.per_ring,
                         hand_approach=self.hand_approach, checkpoint=self.checkpoint, oracle_rows=oracle_rows,
                         clear_pregrasp=self.clear_pregrasp,
                         view_oracle=self.view_oracle, view_copies=self.view_copies, view_choice=self.view_choice)


class ArmVsHand:
    """One SAPIEN source: ``run(seed)`` -> the instance's rows (one per ring, see module docstring)."""

    def __init__(self, sim: Any = None, per_ring: int = 3, polar_deg: tuple[float, ...] = ARM_CHECK_POLAR_DEG,
                 source: Any = None, n_azimuth: int = 8, hand_approach: ApproachContact = "fail",
                 checkpoint: str | Path | None = None,
                 oracle_rows: dict[tuple[int, float], dict[str, str]] | None = None,
                 clear_pregrasp: bool = False, view_oracle: bool = False, view_copies: int | None = None,
                 view_choice: ViewChoice = "random") -> None:
        """``sim``: a SimConfig (a source of its own) or ``source``: an open SimSource (not closed here);
        ``hand_approach``: the floating hand's rule for a contact on the way in ('fail' or 'push');
        ``checkpoint``: the model leg's network (None: the shipped one); ``oracle_rows``: rows of an
        earlier check by (seed, ring) whose oracle columns are reused (only the model leg runs);
        ``clear_pregrasp``: the model leg also drops grasps whose pre-grasp arm meets the fused map;
        ``view_oracle``: also label the model's own view of each ring (``VIEW_COLUMNS``), ``view_copies``
        times over (None: ``n_azimuth``, a ring's budget); ``view_choice``: the model leg's view of a ring
        (:data:`ViewChoice`; 'imagined' scores the ring's ``n_azimuth`` views, the random one among them)."""
        from acevis.train.oracle import GraspOracle

        self.oracle = GraspOracle(sim, polar_deg=polar_deg, n_azimuth=n_azimuth, source=source,
                                  approach_contact=hand_approach)
        self.hand_approach = hand_approach
        self.per_ring = int(per_ring)
        self.polar_deg = tuple(float(p) for p in polar_deg)
        self.checkpoint = checkpoint
        self.oracle_rows = oracle_rows
        self.clear_pregrasp = bool(clear_pregrasp)
        self.view_oracle = bool(view_oracle)
        self.view_copies = int(n_azimuth if view_copies is None else view_copies)
        if view_choice not in ("random", "imagined"):
            raise ValueError(f"arm check: view_choice must be 'random' or 'imagined', got {view_choice!r}")
        self.view_choice: ViewChoice = view_choice
        self._detector: Any = None

    def _model_grasp(self, setup: Any, ring: float, rng: np.random.Generator) -> tuple[Any, NDArray[np.float64]]:
        """The ACE network's best reachable grasp from one view of ``ring`` (see module docstring), or None,
        and that view's ``T_world_cam`` (4, 4)."""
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
        from acevis.core.geometry import CameraIntrinsics

        cfg = source.config
        intr = CameraIntrinsics.from_fov(EVAL_WIDTH, EVAL_HEIGHT, cfg.fov_y_deg)
        vol = TSDFVolume(task_frame_for_bbox(bbox))
        vol.integrate(world.render_depth(setup.T_world_cam0, intr, noise=True), intr, setup.T_world_cam0)
        az = float(rng.uniform(0, 2 * np.pi))
        T = ring_views(bbox.center, ring, 1, self.oracle.distance, az)[0]
        if self.view_choice == "imagined" and ring > 0:
            T = self._imagined_view(vol, bbox, ring_views(bbox.center, ring, self.oracle.n_azimuth,
                                                          self.oracle.distance, az), intr)
        vol.integrate(world.render_depth(T, intr, noise=True), intr, T)
        gen = torch.Generator().manual_seed(int(rng.integers(2**62)))
        grasps = self._detector.detect(vol, bbox, view_direction(T), gen)
        if self.clear_pregrasp:
            from acevis.core.clearance import arm_clear

            grasps, _ = drop_unreachable(grasps, lambda g: arm_clear(vol, source.pregrasp_points(g)))
        else:
            grasps, _ = drop_unreachable(grasps, source.grasp_reachable)
        return (grasps.best() if len(grasps) else None), T

    def _imagined_view(self, vol: Any, bbox: Any, views: NDArray[np.float64], intr: Any) -> NDArray[np.float64]:
        """Of ``views`` (K, 4, 4) ``T_world_cam``, the one whose imagined best grasp quality is highest
        on ``vol`` (the initial view's TSDF), as ACE-NBV scores its candidates; a fixed generator so
        the run's other draws do not move."""
        import torch

        from acevis.core.imagine import imagine

        feats = self._detector.encode(vol)
        im = imagine(self._detector.model, feats, bbox, views, intr, depth_hw=None,
                     generator=torch.Generator().manual_seed(0), centre_sampling=self._detector.centre_sampling,
                     centre_free_tsdf=self._detector.centre_free_tsdf)
        return np.asarray(views[int(np.argmax(im.scores))], np.float64)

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
        rows, views = [], []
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
            leg, T = self._model_leg(setup, ring, rng, hand, state, lab.target)
            row.update(leg)
            rows.append(row)
            views.append((ring, T))
        return self._with_view_oracle(int(seed), rows, views)

    def _with_view_oracle(self, seed: int, rows: list[dict[str, Any]],
                          views: list[tuple[float, NDArray[np.float64]]]) -> list[dict[str, Any]]:
        """``rows`` with ``VIEW_COLUMNS`` filled when ``view_oracle`` is on: the labeller on each ring's
        model view, ``view_copies`` times over (resets the instance, so it runs last)."""
        if not self.view_oracle:
            return rows
        lab = self.oracle.label_views(seed, views, copies=self.view_copies)
        for row, (ring, _T) in zip(rows, views, strict=True):
            row["view_tried"], row["view_ok"] = lab.result.tried.get(ring, 0), lab.result.succeeded.get(ring, 0)
        return rows

    def _model_leg(self, setup: Any, ring: float, rng: np.random.Generator, hand: Any, state: Any,
                   target: str) -> tuple[dict[str, Any], NDArray[np.float64]]:
        """The model columns of one ring (its best grasp tried by the hand, then the arm; state restored)
        and the model's view ``T_world_cam``."""
        from acevis.core.grasp import GraspSet
        from acevis.core.records import GraspOutcome

        world, executor = self.oracle.source.world, self.oracle.source.executor
        best, T = self._model_grasp(setup, ring, rng)
        world.restore_state(state)
        if best is None:
            return {}, T
        trial = hand.run(GraspSet(best.center[None], best.pose[None, :3, :3], np.array([best.width]),
                                  np.array([best.quality])), target)
        world.restore_state(state)
        res = executor.execute(best, target)
        world.restore_state(state)
        ok = res.outcome is GraspOutcome.SUCCESS
        return {"model_q": f"{best.quality:.4f}", "model_hand": int(trial.success[0]), "model_arm": int(ok),
                "model_reason": "success" if ok else str(res.info.get("reason", "failure"))}, T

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
        rows, views = [], []
        for ring in self.polar_deg:
            old = self.oracle_rows.get((seed, ring))
            if old is None:
                raise ValueError(f"arm check: seed {seed} ring {ring:g} deg is not in the --oracle-from folder's arm_check.csv")
            n_ok = int(old["hand_ok"])
            if n_ok:  # the draw run() makes for the arm's picks, so the model's view is the same
                rng.choice(n_ok, size=min(self.per_ring, n_ok), replace=False)
            row: dict[str, Any] = {c: old[c] for c in COLUMNS[:8]}
            row.update(model_q="", model_hand="", model_arm="", model_reason="")
            leg, T = self._model_leg(setup, ring, rng, hand, state, str(setup.info["target"]))
            row.update(leg)
            rows.append(row)
            views.append((ring, T))
        return self._with_view_oracle(seed, rows, views)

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
    if spec.view_choice != "random":
        meta["view_choice"] = spec.view_choice
    if spec.view_oracle:
        meta["view_oracle"] = True
        if spec.view_copies != 8:
            meta["view_copies"] = spec.view_copies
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
    append_rows(spec, seeds, Path(out), "arm_check", COLUMNS + (VIEW_COLUMNS if spec.view_oracle else []), meta, workers,
                progress, desc="arm check instances")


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
    view_n: int = 0
    """Instances whose model view was labelled (``--view-oracle``) ..."""
    view_with: int = 0
    """... and where the floating hand lifted the target from that very view."""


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
                           Counter(r["model_reason"] for r in mm if r["model_reason"] != "success"),
                           sum(bool(r.get("view_tried")) for r in rr), sum(int(r.get("view_ok") or 0) > 0 for r in rr)))
    return out


def arm_check_report(rows: list[dict[str, str]], command: str = "", view_copies: int = 8) -> str:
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
    if any(t.view_n for t in tilts):
        lines += view_oracle_section(rows, view_copies)
    return "\n".join(lines) + "\n"


def view_oracle_section(rows: list[dict[str, str]], view_copies: int = 8) -> list[str]:
    """The report's lines on the oracle of the model's own view (rows with ``VIEW_COLUMNS``): per tilt,
    a grasp exists from the ring (any of its views) against from the very view the model saw, and the
    model's best grasp against the latter, with the instances where the view had one."""
    from acevis.eval.metrics import wilson

    lines = ["\n## The model's own view: does a grasp exist from the side it saw?\n",
             "The ring's oracle above asks whether some view of the ring (8 azimuths, one at 0 deg) leads to a grasp; "
             "the model is given one of them. Here the labeller's floating hand tries that very view "
             f"{view_copies} times, 16 fresh centres and in-plane angles each time (a ring: 8 views of 16). "
             "*Arm, where one exists*: the "
             "arm's success with the model's best grasp on the instances whose view has a grasp.\n",
             "| tilt (deg) | instances | a grasp from the ring (oracle) | a grasp from the model's view | hand grasps "
             "(of centres tried) | arm lifts with the model's grasp | arm - view oracle (points) | "
             "arm, where one exists |", "|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for t in tilt_rows([r for r in rows if r.get("view_tried")]):
        rr = [r for r in rows if r.get("view_tried") and float(r["ring"]) == t.ring]
        have = [r for r in rr if int(r["view_ok"]) > 0]
        hit = sum(bool(r.get("model_q")) and r.get("model_arm") == "1" for r in have)
        e, v, a = wilson(t.with_grasp, t.instances), wilson(t.view_with, t.instances), wilson(t.model_arm, t.instances)
        ok, tried = sum(int(r["view_ok"]) for r in rr), sum(int(r["view_tried"]) for r in rr)
        lines.append(f"| {t.ring:g} | {t.instances} | {_pct(e)} | {_pct(v)} | {ok} ({tried}) | {_pct(a)} | "
                     f"{100 * (a.value - v.value):+.1f} | {_pct(wilson(hit, len(have))) if have else '-'} |")
    return lines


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


def check_command(out: Path, root: Path = Path(".")) -> str:
    """The ``acevis scenes arm-check`` command that reproduces ``out`` (its settings from
    ``out/arm_check.json``, its seeds from the CSV; both read under ``root``, the command run from there)."""
    meta = json.loads((root / out / "arm_check.json").read_text())
    seeds = sorted({int(r["seed"]) for r in read_arm_rows(root / out / "arm_check.csv")})
    first, n = (seeds[0], len(seeds)) if seeds else (ARM_CHECK_SEED_BASE, 0)
    return (f"acevis scenes arm-check --scenes {meta['scenes']} --episodes {n} --seed-base {first} "
            f"--lift-height {meta['lift_height']:g} --per-ring {meta['per_ring']}"
            + (f" --hand-approach {meta['hand_approach']}" if meta.get("hand_approach", "fail") != "fail" else "")
            + (f" --checkpoint {meta['checkpoint']}" if meta.get("checkpoint") else "")
            + (" --clear-pregrasp" if meta.get("clear_pregrasp") else "")
            + (f" --view-choice {meta['view_choice']}" if meta.get("view_choice") else "")
            + (" --view-oracle" if meta.get("view_oracle") else "")
            + (f" --view-copies {meta['view_copies']}" if meta.get("view_copies") else "")
            + (f" --oracle-from {meta['oracle_from']}" if meta.get("oracle_from") else "")
            + f" --out {Path(out).as_posix()}")


def arm_check_page(out: Path, root: Path = Path(".")) -> str:
    """The markdown of ``out/arm_check.md`` from ``out/arm_check.csv`` and the command from its
    settings, with ``out`` and its ``oracle_from`` read relative to ``root`` (the command names ``out``
    as given: to run from ``root``); with ``oracle_from``, the paired comparison with that folder's model."""
    rows = read_arm_rows(root / out / "arm_check.csv")
    meta = json.loads((root / out / "arm_check.json").read_text())
    text = arm_check_report(rows, check_command(out, root), int(meta.get("view_copies", 8)))
    if meta.get("oracle_from"):  # the model it is compared with ran on the same views
        src = Path(meta["oracle_from"])
        text += "\n" + paired_report(rows, read_arm_rows(root / src / "arm_check.csv"),
                                      Path(meta.get("checkpoint") or "shipped").stem, f"{src.name}'s model")
    return text


def write_arm_check_plot(out: Path, root: Path = Path(".")) -> Path:
    """``out/arm_check.png`` (:mod:`acevis.train.arm_check_plot`): the per-tilt lines, with the
    ``oracle_from`` folder's model dashed (named by its view choice where the two differ); ``out`` and
    ``oracle_from`` read under ``root``."""
    from acevis.train.arm_check_plot import plot_tilts, tilt_series

    rows = read_arm_rows(root / out / "arm_check.csv")
    meta = json.loads((root / out / "arm_check.json").read_text())
    name, choice = Path(meta.get("checkpoint") or "shipped").stem, meta.get("view_choice", "random")
    ref, ref_name = None, "reference"
    if meta.get("oracle_from"):
        src = Path(meta["oracle_from"])
        ref = read_arm_rows(root / src / "arm_check.csv")
        ref_choice = json.loads((root / src / "arm_check.json").read_text()).get("view_choice", "random")
        ref_name = f"{ref_choice} view" if ref_choice != choice else f"{src.name}'s model"
    title = (f"{name}, {choice} view of each ring, {len({r['seed'] for r in rows})} instances"
             + (f" (dashed: {ref_name})" if ref is not None else ""))
    return plot_tilts(tilt_series(tilt_rows(rows), None if ref is None else tilt_rows(ref), ref_name),
                      root / out / "arm_check.png", title)


def write_arm_check_report(out: Path) -> Path:
    """``out/arm_check.md`` (:func:`arm_check_page`) and its picture ``out/arm_check.png``
    (:func:`write_arm_check_plot`); returns the markdown's path."""
    md = Path(out) / "arm_check.md"
    md.write_text(arm_check_page(out))
    write_arm_check_plot(out)
    return md


__all__ = ["ARM_CHECK_POLAR_DEG", "ARM_CHECK_SEED_BASE", "COLUMNS", "VIEW_COLUMNS", "ArmCheckSpec", "ArmVsHand", "PairedTilt", "TiltRow",
           "arm_check_page", "arm_check_report", "check_command", "paired_report", "paired_tilts", "read_arm_rows", "run_arm_check",
           "tilt_rows", "view_oracle_section", "write_arm_check_plot",
           "write_arm_check_report"]
