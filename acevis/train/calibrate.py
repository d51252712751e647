"""Calibrating the grasp quality against physics (``acevis calibrate``).

Collect: on held-out scenes (seeds no training or evaluation run uses) the SAPIEN source picks the
target as an evaluation does; per scene ``observation_sets`` observations are fused as the loop
fuses them (the initial view, then 0 .. ``max_views - 1`` candidate views on the rings
``polar_deg``, the last from a ring drawn uniformly, top-down included; noisy 640x480 depth), the
model detector (grasp view = the latest view, its tilt recorded) proposes
grasps with the centres the policies use, and **the best grasp** -- the one the loop would
execute -- is tried in physics twice: with the floating hand (the training labels' protocol) and
with the Panda arm (what ``acevis eval`` counts). Samples are appended per scene to
``OUT/samples.csv``, so a killed run resumes.

Fit: :mod:`acevis.core.model.calibration` on the arm outcome (Platt with the view term by default),
on half the scenes (even seeds), measured on the other half (also per grasp-view tilt, against the
plain map); then refit on all and written into the checkpoint.
"""

from __future__ import annotations

import csv
import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from acevis.core.figures import save_figure
from acevis.core.model.calibration import QualityCalibration, fit_isotonic, fit_platt
from acevis.core.reliability import ece_interval, ece_noise_floor, expected_calibration_error, log_loss
from acevis.presets import TABLE1_POLAR_DEG

FIELDS = ("seed", "set", "n_views", "view_tilt_deg", "raw_quality", "hand_success", "hand_reason", "arm_success",
          "arm_outcome")


@dataclass
class CalibrateConfig:
    """Options of ``acevis calibrate``."""

    scenes: int = 300
    """Held-out scenes (seeds seed .. seed + scenes - 1)."""
    seed: int = 500000
    """First scene seed (training uses 100000.., evaluation 1000000..)."""
    observation_sets: int = 4
    """Observation sets per scene (each gives one executed grasp)."""
    max_views: int = 3
    """Most views fused in one set (the initial view first, then random candidate views)."""
    polar_deg: tuple[float, ...] = TABLE1_POLAR_DEG
    """Rings of the candidate views (degrees from straight down; 0 = the top-down view): the last
    view of a multi-view set, whose direction the grasps approach along, comes from a ring drawn
    uniformly, so every approach the policies use is represented (the rings of ``--preset table1``)."""
    view_term: bool = True
    """Platt: fit the view term (the grasp view's tilt from straight down) as well."""
    view_order: int = 2
    """Platt's view term: 1 linear in the tilt, 2 quadratic (the default since views reach 60 deg)."""
    n_centres: int = 512
    """Grasp centres of the detector (the policies' default)."""
    centre_sampling: str = "auto"
    """Where the detector draws centres: 'auto' (what the checkpoint was trained with, the policies'
    default), 'surface' or 'uniform'. The checkpoint written records it, so the policies' 'auto'
    then samples as the calibration did."""
    method: str = "platt"
    """Calibration map: platt or isotonic."""
    bins: int = 10
    """Equal-width bins of the ECE and the reliability diagram."""

    def __post_init__(self) -> None:
        from acevis.config import ConfigError, check_range, check_ranges

        check_ranges(self, {"scenes": (1, 10_000_000, True), "seed": (0, 2**63 - 1, True),
                            "observation_sets": (1, 1000, True), "max_views": (1, 64, True), "view_order": (1, 2, True),
                            "n_centres": (1, 1_000_000, True), "bins": (2, 1000, True)})
        if not self.polar_deg:
            raise ConfigError("CalibrateConfig.polar_deg needs at least one ring (degrees from vertical), got none")
        for a in self.polar_deg:
            check_range("CalibrateConfig", "polar_deg", a, 0.0, 90.0)
        if self.centre_sampling not in ("auto", "surface", "uniform"):
            raise ConfigError(f"CalibrateConfig.centre_sampling must be auto, surface or uniform, got {self.centre_sampling!r}")
        if self.method not in ("platt", "isotonic"):
            raise ConfigError(f"CalibrateConfig.method must be platt or isotonic, got {self.method!r}")


def _sets(rng: np.random.Generator, T0: np.ndarray, rings: list[np.ndarray], cfg: CalibrateConfig) -> list[list[np.ndarray]]:
    """Observation sets: the initial view, then ``k - 1`` (k uniform in 1..max_views) distinct
    candidate views, the last one from a ring drawn uniformly among the non-empty ``rings``
    (each ``(K_r, 4, 4)`` reachable poses)."""
    pool = [T for r in rings for T in r]
    rings = [r for r in rings if len(r)]
    out = []
    for _ in range(cfg.observation_sets):
        k = int(rng.integers(1, cfg.max_views + 1))
        if k == 1 or not rings:
            out.append([T0])
            continue
        ring = rings[int(rng.integers(len(rings)))]
        last = ring[int(rng.integers(len(ring)))]
        others = [T for T in pool if not np.array_equal(T, last)]
        pick = rng.choice(len(others), size=min(k - 2, len(others)), replace=False).tolist() if k > 2 else []
        out.append([T0] + [others[int(i)] for i in pick] + [last])
    return out


def view_tilt_deg(T_world_cam: np.ndarray) -> float:
    """Angle of a camera's optical axis from straight down (degrees): :func:`view_tilt` of it."""
    from acevis.core.model.calibration import view_tilt

    return float(np.degrees(view_tilt(torch.as_tensor(np.asarray(T_world_cam, np.float64)[:3, 2])).item()))


def collect(model: Any, cfg: CalibrateConfig, out: Path, show_progress: bool = True) -> list[dict[str, Any]]:
    """Run the missing scenes of ``out/samples.csv`` (resumable); returns every sample row."""
    from tqdm import tqdm

    from acevis.core.geometry import task_frame_for_bbox
    from acevis.core.grasp import GraspSet
    from acevis.core.imagine import ModelGraspDetector
    from acevis.core.model.calibration import QualityCalibration
    from acevis.core.records import GraspOutcome
    from acevis.core.tsdf import TSDFVolume
    from acevis.core.views import breyer_candidate_views
    from acevis.sim import SimConfig, SimSource
    from acevis.sim.floating import FloatingHandTrials

    out.mkdir(parents=True, exist_ok=True)
    path = out / "samples.csv"
    rows = read_samples(path)
    done = {int(r["seed"]) for r in rows}
    seeds = [cfg.seed + i for i in range(cfg.scenes) if cfg.seed + i not in done]
    if not seeds:  # everything collected: only the fit is left
        return rows
    if path.is_file():
        with open(path, newline="") as f:
            header = next(csv.reader(f), [])
        if header and tuple(header) != FIELDS:
            raise ValueError(f"calibrate: {path} has the columns {header}, this version writes {list(FIELDS)}; use "
                             "another --out (with every scene of --scenes collected, the old samples are only refitted)")
    saved_cal, model.calibration = model.calibration, QualityCalibration()  # collect raw qualities
    src = SimSource(SimConfig())
    trials = FloatingHandTrials(src.world)
    det = ModelGraspDetector(model=model, n_centres=cfg.n_centres, centre_sampling=cfg.centre_sampling)  # type: ignore[arg-type]
    cfg.centre_sampling = det.centre_sampling
    new_file = not path.is_file()
    bar = tqdm(seeds, desc="calibration scenes", unit="scene", disable=not show_progress, dynamic_ncols=True)
    try:
        with open(path, "a", newline="") as f:
            wr = csv.DictWriter(f, fieldnames=FIELDS)
            if new_file:
                wr.writeheader()
            for seed in bar:
                try:
                    setup = src.reset(seed)
                except RuntimeError as e:  # no valid target in this scene: skip it, say so
                    print(f"calibrate: scene {seed} skipped ({e})", flush=True)
                    continue
                w = src.world
                target = src.target.name if src.target is not None else None
                rng = np.random.default_rng(np.random.SeedSequence([seed, 0xCA1B]))
                gen = torch.Generator().manual_seed(seed)
                rings = []
                for polar in cfg.polar_deg:
                    res = src.resolve_views(breyer_candidate_views(setup.target_bbox, polar_deg=(float(polar),)))
                    rings.append(np.asarray(res.T_world_cam)[np.asarray(res.reachable, bool)])
                trials.hand  # noqa: B018 -- the hand joins this scene first: a saved state must hold every body
                state = w.save_state()
                for si, views in enumerate(_sets(rng, setup.T_world_cam0, rings, cfg)):
                    vol = TSDFVolume(task_frame_for_bbox(setup.target_bbox))
                    for T in views:
                        vol.integrate(w.render_depth(T, noise=True), w.intrinsics, T)
                    gs = det.detect(vol, setup.target_bbox, views[-1][:3, 2], gen)
                    if len(gs) == 0:
                        continue
                    best = gs[0]
                    hand = trials.run(GraspSet(best.pose[None, :3, 3], best.pose[None, :3, :3], np.array([best.width]),
                                               np.array([best.quality])), target_name=target)
                    w.restore_state(state)
                    arm = src.executor.execute(best, target)
                    w.restore_state(state)
                    row = {"seed": seed, "set": si, "n_views": len(views), "view_tilt_deg": f"{view_tilt_deg(views[-1]):.2f}",
                           "raw_quality": f"{best.quality:.6f}",
                           "hand_success": int(hand.success[0]), "hand_reason": hand.reasons[0],
                           "arm_success": int(arm.outcome is GraspOutcome.SUCCESS), "arm_outcome": arm.outcome.value}
                    wr.writerow(row)
                    rows.append(row)
                f.flush()
                bar.set_postfix(samples=len(rows))
    finally:
        model.calibration = saved_cal
        src.close()
    return rows


def read_samples(path: Path) -> list[dict[str, Any]]:
    if not path.is_file():
        return []
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _fit(q: np.ndarray, y: np.ndarray, method: str, tilt: np.ndarray | None = None, view_order: int = 1) -> QualityCalibration:
    if method == "platt":
        return fit_platt(q, y, tilt, view_order=view_order)
    if method == "isotonic":
        return fit_isotonic(q, y)
    raise ValueError(f"calibrate: --method must be platt or isotonic, got {method!r}")


def sample_tilts(rows: list[dict[str, Any]]) -> np.ndarray | None:
    """The grasp views' tilts (radians) of every sample, or None when a sample lacks one (samples
    collected before the view term)."""
    vals = [r.get("view_tilt_deg") for r in rows]
    if any(v in (None, "") for v in vals):
        return None
    return np.radians(np.array([float(v) for v in vals if v is not None]))


def by_view(q_raw: np.ndarray, y: np.ndarray, tilt: np.ndarray, calibrated: dict[str, np.ndarray]) -> list[dict[str, Any]]:
    """Per grasp-view tilt (rounded to 5 degrees): n, success rate, mean raw quality and the mean
    of each map in ``calibrated`` (a map is right for a view when its mean matches the rate)."""
    deg = 5 * np.round(np.degrees(tilt) / 5)
    out = []
    for d in np.unique(deg):
        m = deg == d
        out.append({"tilt_deg": float(d), "n": int(m.sum()), "success": float(y[m].mean()), "mean_q_raw": float(q_raw[m].mean()),
                    **{f"mean_q_{k}": float(v[m].mean()) for k, v in calibrated.items()}})
    return out


CV_FOLDS = 5
"""Folds of the cross-validated measurement in :func:`fit_report` (by scene seed)."""


def crossval_qualities(q: np.ndarray, y: np.ndarray, seed: np.ndarray, method: str,
                       tilt: np.ndarray | None = None, folds: int = CV_FOLDS, view_order: int = 1) -> np.ndarray:
    """Out-of-fold calibrated qualities ``(N,)``: the samples of the scenes with ``seed % folds ==
    k`` mapped by a calibration fitted on all other scenes."""
    out = np.empty_like(q, dtype=np.float64)
    fold = seed % folds
    for k in np.unique(fold):
        m = fold == k
        cal = _fit(q[~m], y[~m], method, None if tilt is None else tilt[~m], view_order)
        out[m] = cal.apply_numpy(q[m], None if tilt is None else tilt[m])
    return out


def fit_report(rows: list[dict[str, Any]], cfg: CalibrateConfig, outcome: str = "arm_success") -> tuple[QualityCalibration, dict[str, Any]]:
    """Fit on even seeds, measure on odd ones, then refit on all; the report holds ECE, log loss and
    reliability tables before and after, on the held-out half, and (``cv_*``) the same measured on
    every sample by 5-fold cross-validation over scenes, with a scene-bootstrap 95 % interval and
    the ECE a perfectly calibrated model would show on as many samples (the noise floor). With the view term (Platt, samples
    that record their grasp view's tilt) it also fits the plain map, for comparison, and tabulates
    both per view tilt (``by_view_test``)."""
    if len(rows) < 40:
        raise ValueError(f"calibrate: {len(rows)} samples are too few to fit a calibration (want >= 40)")
    seed = np.array([int(r["seed"]) for r in rows])
    q = np.array([float(r["raw_quality"]) for r in rows])
    y = np.array([int(r[outcome]) for r in rows], dtype=np.float64)
    tilt = sample_tilts(rows) if (cfg.view_term and cfg.method == "platt") else None
    fit_m, test_m = seed % 2 == 0, seed % 2 == 1
    half = _fit(q[fit_m], y[fit_m], cfg.method, None if tilt is None else tilt[fit_m], cfg.view_order)
    q_test_cal = half.apply_numpy(q[test_m], None if tilt is None else tilt[test_m])
    ece_raw, table_raw = expected_calibration_error(q[test_m], y[test_m], cfg.bins)
    ece_cal, table_cal = expected_calibration_error(q_test_cal, y[test_m], cfg.bins)
    final = _fit(q, y, cfg.method, tilt, cfg.view_order)
    ece_all, table_all = expected_calibration_error(final.apply_numpy(q, tilt), y, cfg.bins)
    report = {
        "samples": len(rows), "scenes": len(set(seed.tolist())), "outcome": outcome, "method": cfg.method,
        "view_term": tilt is not None, "view_term_c_per_rad": final.c, "view_term_c2_per_rad2": final.c2,
        "view_order": cfg.view_order if tilt is not None else 0,
        "success_rate": float(y.mean()), "mean_raw_quality": float(q.mean()),
        "hand_success_rate": float(np.mean([int(r["hand_success"]) for r in rows])),
        "fit_samples": int(fit_m.sum()), "test_samples": int(test_m.sum()),
        "test_ece_raw": ece_raw, "test_ece_calibrated": ece_cal,
        "test_log_loss_raw": log_loss(q[test_m], y[test_m]), "test_log_loss_calibrated": log_loss(q_test_cal, y[test_m]),
        "all_ece_calibrated_in_sample": ece_all,
        "reliability_test_raw": table_raw, "reliability_test_calibrated": table_cal, "reliability_all_final": table_all,
        "config": asdict(cfg),
    }
    # every sample held out once: 5 folds by scene, each predicted by a map fitted on the others
    q_cv = crossval_qualities(q, y, seed, cfg.method, tilt, view_order=cfg.view_order)
    floor = ece_noise_floor(q_cv, cfg.bins)
    report.update(cv_folds=CV_FOLDS, cv_ece_raw=expected_calibration_error(q, y, cfg.bins)[0],
                  cv_ece_calibrated=expected_calibration_error(q_cv, y, cfg.bins)[0],
                  reliability_cv_calibrated=expected_calibration_error(q_cv, y, cfg.bins)[1],
                  cv_ece_calibrated_ci95=ece_interval(q_cv, y, seed, cfg.bins),
                  cv_ece_perfectly_calibrated_mean=floor[0], cv_ece_perfectly_calibrated_p95=floor[1],
                  cv_log_loss_calibrated=log_loss(q_cv, y))
    if tilt is not None:
        plain = _fit(q[fit_m], y[fit_m], cfg.method)
        q_test_plain = plain.apply_numpy(q[test_m])
        report.update(test_ece_calibrated_without_view_term=expected_calibration_error(q_test_plain, y[test_m], cfg.bins)[0],
                      test_log_loss_calibrated_without_view_term=log_loss(q_test_plain, y[test_m]),
                      by_view_test=by_view(q[test_m], y[test_m], tilt[test_m],
                                           {"calibrated": q_test_cal, "without_view_term": q_test_plain}))
    final.info = {k: v for k, v in report.items() if not k.startswith("reliability") and k != "by_view_test"}
    return final, report


def reliability_plot(report: dict[str, Any], path: Path) -> None:
    """Reliability diagram (held-out half): mean quality vs success rate per bin, raw and calibrated;
    with the view term a second panel per grasp-view tilt: success rate beside the mean quality of
    each map."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    views = report.get("by_view_test") or []
    fig, axes = plt.subplots(1, 2 if views else 1, figsize=(9.2 if views else 4.6, 4.2), dpi=120, squeeze=False)
    ax = axes[0, 0]
    ax.plot([0, 1], [0, 1], color="0.6", lw=1, ls="--", label="perfectly calibrated")
    series = [("reliability_test_raw", f"raw (ECE {report['test_ece_raw']:.3f})", "tab:red"),
              ("reliability_test_calibrated", f"calibrated (ECE {report['test_ece_calibrated']:.3f})", "tab:blue")]
    if "reliability_cv_calibrated" in report:
        series.append(("reliability_cv_calibrated", f"calibrated, 5-fold CV on all {report['samples']} "
                       f"(ECE {report['cv_ece_calibrated']:.3f})", "tab:green"))
    for key, label, colour in series:
        t = report[key]
        ax.plot([b["mean_q"] for b in t], [b["success"] for b in t], "o-", color=colour, label=label)
        for b in t:
            ax.annotate(str(b["n"]), (b["mean_q"], b["success"]), fontsize=6, xytext=(3, -8), textcoords="offset points",
                        color=colour)
    ax.set_xlabel("predicted quality of the executed (best) grasp")
    ax.set_ylabel(f"success rate ({report['outcome'].replace('_', ' ')})")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1.02)
    ax.set_title(f"held-out scenes: odd seeds ({report['test_samples']} grasps)"
                 + (", or every grasp by cross-validation" if "reliability_cv_calibrated" in report else ""), fontsize=9)
    ax.legend(fontsize=7, loc="upper left")
    if views:
        ax = axes[0, 1]
        x = np.arange(len(views))
        bars = (("success", "success rate", "0.3"), ("mean_q_calibrated", "mean q, with the view term", "tab:blue"),
                ("mean_q_without_view_term", "mean q, one map for all views", "tab:orange"))
        for k, (key, label, colour) in enumerate(bars):
            ax.bar(x + (k - 1) * 0.27, [b[key] for b in views], 0.27, color=colour, label=label)
        ax.set_xticks(x, [f"{b['tilt_deg']:.0f} deg\nn={b['n']}" for b in views])
        ax.set_xlabel("grasp view: angle from straight down")
        ax.set_ylim(0, 1.02)
        ax.set_title("held-out grasps per view", fontsize=9)
        ax.legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)


def run_calibration(checkpoint: str | Path | None, cfg: CalibrateConfig, out: str | Path, write_to: str | Path | None,
                    show_progress: bool = True) -> dict[str, Any]:
    """Collect (resumable), fit, plot, and write the calibrated checkpoint to ``write_to`` (None:
    only the report). Returns the report."""
    from acevis.core.model.checkpoint import load_checkpoint, load_model, save_checkpoint

    out = Path(out)
    model = load_model(checkpoint)
    t0 = time.perf_counter()
    rows = collect(model, cfg, out, show_progress)
    cal, report = fit_report(rows, cfg)
    report["collect_seconds_this_run"] = time.perf_counter() - t0
    report["checkpoint"] = str(getattr(model, "checkpoint_path", checkpoint))
    report["checkpoint_sha256"] = str(getattr(model, "checkpoint_hash", ""))
    (out / "calibration.json").write_text(json.dumps({"calibration": cal.to_dict(), "report": report}, indent=1))
    reliability_plot(report, out / "reliability.png")
    if write_to is not None:
        obj = load_checkpoint(checkpoint)
        model.calibration = cal
        from acevis.core.imagine import resolve_centre_sampling

        meta = dict(obj.get("meta", {}), calibrated_from_sha256=report["checkpoint_sha256"],
                    centre_sampling=resolve_centre_sampling(model, cfg.centre_sampling))
        report["written_sha256"] = save_checkpoint(write_to, model, meta, extra=obj.get("extra"))
        report["written_to"] = str(write_to)
    return report
