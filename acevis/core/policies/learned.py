"""Learned NBV policies: ACE-NBV (paper Sec. 4.3), its two Table-1 ablations, and GIGA-NBV.

``ace-nbv``: the candidate views of Breyer et al. (:func:`candidate_poses`); the model imagines
the target's grasp affordances under every candidate in one batched :func:`imagine` call (grasp
view = the candidate's optical axis, the same grasp centres for all views) and the next view is
the reachable candidate with the highest imagined best quality. The loop stops when the best
*current* quality exceeds q_max or after T_max views. Each candidate's imagined depth and
quality map go into its :class:`CandidateView` (logged). Candidates within
``visited_angle_deg`` of a view already taken are not chosen (imagining from a view already
observed adds no information and would loop).

``ace-nbv-no-geo-ray`` / ``ace-nbv-no-nvs``: the same planner with the ablated models of
Table 1 (C_ray/C_geo replaced by the centre feature; no depth-synthesis branch), loaded from
their own checkpoints (:data:`VARIANT_CHECKPOINTS`); the loaded model's config must match the
variant. Without a depth branch the imagined depth maps are absent; quality maps remain.

``giga-nbv`` (GIGA baseline): the next view looks along the approach axis of the best grasp
predicted on the current TSDF. With the model detector the model predicts grasps at the same
centres for a hemisphere of approach directions (it is view-aware: the loop's own grasps all
approach along the current view); with the geometric detector its grasps (free orientations)
are used. The camera is placed on that axis, looking at the grasp centre from the candidate
distance; if the arm cannot reach it, the reachable candidate whose optical axis is closest to
the approach direction is taken.

The model is loaded once per process and checkpoint, and its encoded features are shared by the
detector and the planner within a step (``StepContext.cache["ace_features"]``).
"""

from __future__ import annotations

import functools
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from acevis.core.loop import Plan, StepContext
from acevis.core.policies import register_policy
from acevis.core.policies.base import (
    CandidateViewConfig,
    DetectorChoice,
    PolicyBase,
    argmax_reachable,
    candidate_poses,
    make_detector,
)
from acevis.core.records import CandidateView, StopReason
from acevis.core.views import view_direction

FEATURES_KEY = "ace_features"
"""``StepContext.cache`` key of the step's encoded :class:`acevis.core.imagine.SceneFeatures`."""

VARIANT_CHECKPOINTS: dict[str, str] = {
    "ace-nbv": "ace_nbv.pt",
    "ace-nbv-no-geo-ray": "ace_nbv_no_geo_ray.pt",
    "ace-nbv-no-nvs": "ace_nbv_no_nvs.pt",
    "giga-nbv": "ace_nbv.pt",
}
"""Default checkpoint file (in ``acevis/core/model/weights/``) of each learned policy."""

VARIANT_FLAGS: dict[str, dict[str, bool]] = {
    "ace-nbv": {"use_geo_ray": True, "use_nvs": True},
    "ace-nbv-no-geo-ray": {"use_geo_ray": False},
    "ace-nbv-no-nvs": {"use_nvs": False},
    "giga-nbv": {},
}
"""ModelConfig flags the loaded checkpoint must have for each variant."""


class VariantMismatchError(ValueError):
    """The checkpoint given for an ablation was trained with other ablation flags."""


def default_checkpoint(variant: str) -> Path:
    """Where the checkpoint of ``variant`` is shipped."""
    from acevis.core.model.checkpoint import DEFAULT_CHECKPOINT

    return DEFAULT_CHECKPOINT.with_name(VARIANT_CHECKPOINTS[variant])


@functools.lru_cache(maxsize=4)
def _cached_model(path: str, device: str, mtime_ns: int, size: int) -> Any:
    """One model per file version and device in a process (a rewritten file is loaded again)."""
    from acevis.core.model.checkpoint import load_model

    return load_model(path, device=device)


def load_variant_model(variant: str, checkpoint: str = "", device: str = "cpu") -> Any:
    """The model of ``variant`` (cached per process), checked against :data:`VARIANT_FLAGS`."""
    from acevis.core.model.checkpoint import CheckpointError

    path = Path(checkpoint) if checkpoint else default_checkpoint(variant)
    if not path.is_file():
        hint = "" if checkpoint else (
            f" (no {variant} checkpoint is shipped: train one with `acevis train` using the {variant} model flags "
            f"{VARIANT_FLAGS[variant]}, then set the policy's checkpoint parameter to its path or put it at {path})"
        )
        raise CheckpointError(f"{variant}: checkpoint {path}: no such file{hint}")
    st = path.stat()
    model = _cached_model(str(path.resolve()), str(device), st.st_mtime_ns, st.st_size)
    check_variant(variant, model.cfg, path)
    return model


def check_variant(variant: str, model_cfg: Any, path: Any = "<model>") -> None:
    wrong = {k: getattr(model_cfg, k) for k, v in VARIANT_FLAGS[variant].items() if getattr(model_cfg, k) != v}
    if wrong:
        raise VariantMismatchError(
            f"{variant}: checkpoint {path} was trained with {wrong}, the variant needs {VARIANT_FLAGS[variant]}"
        )


def near_visited(poses: NDArray[np.float64], visited: list[NDArray[np.float64]], angle_deg: float,
                 distance: float) -> NDArray[np.bool_]:
    """Which candidate poses (K, 4, 4) are within ``angle_deg`` of a visited view's optical axis
    and ``distance`` metres of its position (K,) bool."""
    if not visited or angle_deg <= 0:
        return np.zeros(len(poses), bool)
    V = np.asarray(visited, dtype=np.float64).reshape(-1, 4, 4)
    cos = view_direction(poses) @ view_direction(V).T  # (K, M)
    dist = np.linalg.norm(poses[:, None, :3, 3] - V[None, :, :3, 3], axis=-1)
    return np.any((cos >= np.cos(np.deg2rad(angle_deg))) & (dist <= distance), axis=1)


@dataclass
class LearnedPolicyConfig(DetectorChoice, CandidateViewConfig):
    """Shared options of the learned policies (the model, its detector and the candidate views)."""

    detector: Literal["geometric", "model", "checked", "6dof"] = "model"
    """Grasp detector on the TSDF: 'model' (the ACE-NBV network, grasp view = the current view),
    'checked' (the network's grasps that pass the geometric detector's tests on the same TSDF),
    'geometric' (model-free antipodal) or '6dof' (the learned GIGA-style network, any approach);
    the planner always uses the model."""
    checkpoint: str = ""
    """Model checkpoint file ('' = the one shipped for this policy, see VARIANT_CHECKPOINTS)."""
    model_device: str = "cpu"
    """Torch device of the model (cpu or cuda; the TSDF stays on the loop's --device)."""
    n_centres: int = 512
    """Grasp centres per view (detection and imagination)."""
    centre_sampling: Literal["auto", "surface", "uniform"] = "auto"
    """Where grasp centres are drawn: 'surface' (the observed target surface facing the view, pushed
    0-4.5 cm along it, plus 20 % uniform: datagen v2's distribution), 'uniform' in the bbox, or
    'auto': what the checkpoint was trained (and calibrated) with."""
    visited_angle_deg: float = 5.0
    """Never choose a candidate within this angle (and visited_distance) of a view already taken (0: allow)."""
    visited_distance: float = 0.05
    """... and this distance (metres) of its camera position."""

    def __post_init__(self) -> None:
        from acevis.config import check_device, check_ranges

        super().__post_init__()
        check_device(self.model_device, f"{type(self).__name__}.model_device")
        check_ranges(self, {"n_centres": (1, 1_000_000, True), "visited_angle_deg": (0.0, 180.0, False),
                            "visited_distance": (0.0, 10.0, False)})


@dataclass
class AceNBVConfig(LearnedPolicyConfig):
    """ACE-NBV: go where the imagined grasp affordances of the target are best (paper Sec. 4.3)."""

    imagine_depth: bool = True
    """Also imagine each candidate's depth map (logged; does not change the choice)."""
    map_width: int = 40
    """Width in pixels of the imagined depth and quality maps."""
    map_height: int = 30
    """Height in pixels of the imagined depth and quality maps."""
    depth_mode: Literal["grid", "exact"] = "grid"
    """Imagined depth: 'grid' (SDF decoded once on the TSDF grid, fast) or 'exact' (decoder at every sample)."""
    imagine_unreachable: bool = True
    """Imagine unreachable candidates too (logged for inspection; never chosen)."""
    min_score: float = 0.0
    """Stop (no_gain) when the best reachable imagined quality is below this (0: never)."""
    stop_on_no_gain: bool = False
    """Stop (no_gain) when no allowed candidate's imagined best quality exceeds the current view's
    best grasp (calibrated qualities make the two comparable): the loop then executes that grasp."""

    def __post_init__(self) -> None:
        from acevis.config import check_ranges

        super().__post_init__()
        check_ranges(self, {"map_width": (1, 4096, True), "map_height": (1, 4096, True), "min_score": (0.0, 1.0, False)})


class _LearnedBase(PolicyBase):
    """Model loading, detector choice and per-step feature sharing."""

    variant = "ace-nbv"

    def __init__(self, cfg: LearnedPolicyConfig, model: Any | None = None) -> None:
        self.cfg = cfg
        if model is None:
            model = load_variant_model(self.variant, cfg.checkpoint, cfg.model_device)
        else:
            check_variant(self.variant, model.cfg)
        self.model = model.eval()
        from acevis.core.imagine import resolve_centre_sampling

        self.centre_sampling = resolve_centre_sampling(self.model, cfg.centre_sampling)
        if cfg.detector in ("model", "checked"):
            from acevis.core.imagine import ModelGraspDetector

            detector: Any = ModelGraspDetector(model=self.model, n_centres=cfg.n_centres,
                                               centre_sampling=self.centre_sampling,
                                               centre_free_tsdf=cfg.centre_free_tsdf)
            if cfg.detector == "checked":
                from acevis.core.checked import CheckedModelDetector

                detector = CheckedModelDetector(detector)
        else:
            detector = make_detector(cfg, cfg.model_device)
        super().__init__(detector)
        self.name = self.variant
        self.checkpoint_hash = str(getattr(self.model, "checkpoint_hash", ""))

    def features(self, ctx: StepContext) -> Any:
        """The step's encoded TSDF, computed once and shared through ``ctx.cache``."""
        feats = ctx.cache.get(FEATURES_KEY)
        if feats is None:
            if hasattr(self.detector, "encode"):
                feats = self.detector.encode(ctx.volume)
            else:
                from acevis.core.imagine import encode_volume

                feats = encode_volume(self.model, ctx.volume)
            ctx.cache[FEATURES_KEY] = feats
        return feats

    def detect(self, ctx: StepContext) -> Any:
        if self.cfg.detector == "model":
            feats = self.features(ctx)
            return self.detector.detect(feats, ctx.setup.target_bbox, view_direction(ctx.observation.T_world_cam),
                                        ctx.generator)
        return super().detect(ctx)


class AceNBV(_LearnedBase):
    """The ACE-NBV planner (also the ablations, through ``variant``)."""

    cfg: AceNBVConfig

    def __init__(self, cfg: AceNBVConfig, variant: str = "ace-nbv", model: Any | None = None) -> None:
        self.variant = variant
        super().__init__(cfg, model)

    def plan(self, ctx: StepContext) -> Plan:
        from acevis.core.imagine import imagine

        cfg = self.cfg
        poses, reachable = candidate_poses(ctx, cfg)
        if len(poses) == 0 or not reachable.any():
            return Plan([CandidateView(p, 0.0, bool(r)) for p, r in zip(poses, reachable, strict=True)], None,
                        StopReason.NO_CANDIDATES)
        visited = near_visited(poses, ctx.visited, cfg.visited_angle_deg, cfg.visited_distance)
        allowed = reachable & ~visited
        idx = np.arange(len(poses)) if cfg.imagine_unreachable else np.flatnonzero(reachable)
        t0 = time.perf_counter()
        feats = self.features(ctx)
        hw = (int(cfg.map_height), int(cfg.map_width))
        with_depth = cfg.imagine_depth and self.model.sdf_decoder is not None
        im = imagine(self.model, feats, ctx.setup.target_bbox, poses[idx], ctx.observation.intrinsics,
                     n_centres=cfg.n_centres, depth_hw=hw if with_depth else None, map_hw=hw,
                     generator=ctx.generator, depth_mode=cfg.depth_mode, centre_sampling=self.centre_sampling,
                     centre_free_tsdf=cfg.centre_free_tsdf)
        scores = np.zeros(len(poses))
        scores[idx] = im.scores
        slot = {int(i): j for j, i in enumerate(idx)}
        cands: list[CandidateView] = []
        for i in range(len(poses)):
            j = slot.get(i)
            extras: dict[str, Any] = {"visited": bool(visited[i]), "imagined": j is not None}
            if j is not None:
                n_best = int(np.argmax(im.qualities[j])) if im.qualities.shape[1] else 0
                extras["best_centre"] = im.centres[j, n_best] if im.centres.shape[1] else np.zeros(3)
            cands.append(CandidateView(
                T_world_cam=poses[i], score=float(scores[i]), reachable=bool(reachable[i]),
                imagined_depth=None if (j is None or im.depth is None) else im.depth[j],
                quality_map=None if j is None else im.quality_maps[j], extras=extras,
            ))
        chosen = argmax_reachable(scores, allowed)
        info = {
            "max_imagined_quality": float(scores[allowed].max()) if allowed.any() else 0.0,
            "imagine_time": time.perf_counter() - t0,
            **{f"imagine_{k}": v for k, v in im.timings.items()},
        }
        if chosen is None:
            return Plan(cands, None, StopReason.NO_CANDIDATES, info)
        if cfg.min_score > 0 and scores[chosen] < cfg.min_score:
            return Plan(cands, None, StopReason.NO_GAIN, info)
        if cfg.stop_on_no_gain:
            current = float(ctx.grasps.qualities.max()) if len(ctx.grasps) else 0.0
            if scores[chosen] <= current:
                return Plan(cands, None, StopReason.NO_GAIN, dict(info, current_best_quality=current))
        return Plan(cands, chosen, info=info)


@dataclass
class GigaNBVConfig(LearnedPolicyConfig):
    """GIGA-NBV: look along the approach axis of the best grasp predicted on the current TSDF."""

    direction_polar_deg: tuple[float, ...] = (0.0, 15.0, 30.0, 45.0, 60.0)
    """Model detector: approach directions scored, angles from straight down (degrees)..."""
    direction_n_azimuth: int = 8
    """... times this many azimuths each (one direction at 0 deg)."""

    def __post_init__(self) -> None:
        from acevis.config import ConfigError, check_range

        super().__post_init__()
        check_range("GigaNBVConfig", "direction_n_azimuth", self.direction_n_azimuth, 1, 360, integer=True)
        if not self.direction_polar_deg:
            raise ConfigError("GigaNBVConfig.direction_polar_deg needs at least one angle (degrees from vertical), got none")
        for a in self.direction_polar_deg:
            check_range("GigaNBVConfig", "direction_polar_deg", a, 0.0, 90.0)


class GigaNBV(_LearnedBase):
    """The GIGA baseline: next view = the best grasp's approach direction."""

    variant = "giga-nbv"
    cfg: GigaNBVConfig

    def _directions(self) -> NDArray[np.float64]:
        cfg = self.cfg
        out = []
        for polar in cfg.direction_polar_deg:
            n = 1 if polar == 0 else max(1, int(cfg.direction_n_azimuth))
            for k in range(n):
                th, ph = np.deg2rad(polar), 2 * np.pi * k / n
                # approach direction: from the hand towards the object (downwards-ish)
                out.append([-np.sin(th) * np.cos(ph), -np.sin(th) * np.sin(ph), -np.cos(th)])
        return np.asarray(out, dtype=np.float64)

    def best_grasp(self, ctx: StepContext) -> tuple[NDArray[np.float64], NDArray[np.float64], float] | None:
        """(centre (3,), unit approach (3,), quality) of the best grasp: the step's detected one
        with ``detector=geometric``, else (or when the step has none: with ``reachable_only`` the
        executable set can be empty while the network still names a direction to look along) the
        best the network predicts over all directions on the current TSDF."""
        if self.cfg.detector != "model":
            g = ctx.grasps.best()
            if g is not None:
                return g.center, g.approach / np.linalg.norm(g.approach), g.quality
        from acevis.core.imagine import grasp_centres, predict_grasps_world

        feats = self.features(ctx)
        dirs = self._directions()
        c = grasp_centres(feats, ctx.setup.target_bbox, dirs, self.cfg.n_centres, ctx.generator, self.centre_sampling)
        q = predict_grasps_world(self.model, feats, c, dirs)["quality"]  # (D, N)
        d, n = np.unravel_index(int(np.argmax(q)), q.shape)
        return c[d, n], dirs[d], float(q[d, n])

    def plan(self, ctx: StepContext) -> Plan:
        from acevis.core.geometry import look_at

        cfg = self.cfg
        poses, reachable = candidate_poses(ctx, cfg)
        best = self.best_grasp(ctx)
        if best is None:
            return Plan([CandidateView(p, 0.0, bool(r)) for p, r in zip(poses, reachable, strict=True)], None,
                        StopReason.NO_CANDIDATES, {"reason": "no grasp predicted"})
        centre, approach, quality = best
        radius = 0.5 * float(ctx.setup.target_bbox.size[2]) + cfg.distance
        info: dict[str, Any] = {"grasp_centre": centre, "grasp_approach": approach, "grasp_quality": quality}
        along_ok = False
        if ctx.source.recorded_views() is None and approach[2] < 0:  # a camera below the table is pointless
            want = look_at(centre - radius * approach, centre)[None]
            res = ctx.source.resolve_views(want)
            along = np.asarray(res.T_world_cam, dtype=np.float64)
            along_ok = bool(np.asarray(res.reachable)[0]) and not near_visited(
                along, ctx.visited, cfg.visited_angle_deg, cfg.visited_distance)[0]
            if along_ok:
                poses = np.concatenate([poses, along])
                reachable = np.concatenate([reachable, [True]])
        scores = view_direction(poses) @ approach if len(poses) else np.zeros(0)  # cos(optical axis, approach)
        visited = near_visited(poses, ctx.visited, cfg.visited_angle_deg, cfg.visited_distance)
        cands = [CandidateView(poses[i], float(scores[i]), bool(reachable[i]),
                               extras={"visited": bool(visited[i]), "along_grasp": bool(along_ok and i == len(poses) - 1)})
                 for i in range(len(poses))]
        chosen = len(poses) - 1 if along_ok else argmax_reachable(scores, reachable & ~visited)
        info["along_grasp_reachable"] = along_ok
        if chosen is None:
            return Plan(cands, None, StopReason.NO_CANDIDATES, info)
        return Plan(cands, int(chosen), info=info)


@register_policy("ace-nbv", AceNBVConfig, "ACE-NBV: next view = argmax of imagined grasp quality (the paper)")
def _make_ace(cfg: AceNBVConfig) -> AceNBV:
    return AceNBV(cfg, "ace-nbv")


@register_policy("ace-nbv-no-geo-ray", AceNBVConfig, "ablation: ACE-NBV without C_ray/C_geo (centre feature only)")
def _make_ace_no_geo(cfg: AceNBVConfig) -> AceNBV:
    return AceNBV(cfg, "ace-nbv-no-geo-ray")


@register_policy("ace-nbv-no-nvs", AceNBVConfig, "ablation: ACE-NBV without the novel-view depth branch")
def _make_ace_no_nvs(cfg: AceNBVConfig) -> AceNBV:
    return AceNBV(cfg, "ace-nbv-no-nvs")


@register_policy("giga-nbv", GigaNBVConfig, "GIGA baseline: next view along the best predicted grasp's approach")
def _make_giga(cfg: GigaNBVConfig) -> GigaNBV:
    return GigaNBV(cfg)
