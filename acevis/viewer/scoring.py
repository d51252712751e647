"""Scoring views on demand: what the interactive panel asks when the user clicks "imagine".

A :class:`ViewScorer` takes one recorded step (its fused TSDF) and K camera poses and returns, per
view, what the policy would have seen: the score, the imagined depth, the quality map and the
best imagined grasp. Two scorers exist:

* :class:`ModelScorer` ("ace-nbv"): the ACE-NBV network (:func:`acevis.core.imagine.imagine`);
  the TSDF is encoded once per step and cached, so further queries on that step cost only the
  decoders;
* :class:`InformationGainScorer` ("breyer-ig"): Breyer et al.'s information gain
  (:func:`acevis.core.information_gain.information_gain`); it has no grasps or quality map, its
  "map" is the per-ray gain image and its depth the TSDF ray-cast.

The viewer only ever talks to the :class:`ViewScorer` protocol, so other scorers plug in.
"""

from __future__ import annotations

import threading
import time
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch
from numpy.typing import NDArray

from acevis.core.geometry import Bbox, CameraIntrinsics
from acevis.core.grasp import Grasp
from acevis.core.records import EpisodeStart, StepRecord


class ScorerUnavailable(RuntimeError):
    """A scorer that cannot run here (no checkpoint, a module missing); the message says why."""


@dataclass
class ViewResult:
    """One scored view.

    T_world_cam (4, 4); score (the scorer's unit, see :attr:`ViewScorer.unit`); imagined_depth
    (h, w) float32 metres (0 = no surface) or None; quality_map (h, w) float32 in [0, 1] (NaN where
    no grasp centre projects) or None; map_kind names what ``quality_map`` holds ("quality" or
    "information gain"); best_grasp: the view's best imagined grasp (world frame) or None.
    """

    T_world_cam: NDArray[np.float64]
    score: float
    imagined_depth: NDArray[np.float32] | None
    quality_map: NDArray[np.float32] | None
    best_grasp: Grasp | None = None
    map_kind: str = "quality"
    extras: dict[str, Any] = field(default_factory=dict)


@dataclass
class ScoreResult:
    """What a scorer returns for K views: ``views`` in the order asked, wall ``seconds`` for the
    whole call, per-stage ``timings`` and ``encoded`` (whether the TSDF was encoded in this call)."""

    scorer: str
    views: list[ViewResult]
    seconds: float
    timings: dict[str, float] = field(default_factory=dict)
    encoded: bool = False
    notes: list[str] = field(default_factory=list)
    """What the numbers rest on when it is not the recording's own (e.g. a checkpoint not shipped)."""

    @property
    def scores(self) -> NDArray[np.float64]:
        return np.array([v.score for v in self.views], np.float64)


class ViewScorer(Protocol):
    """Scores camera poses on one step's fused TSDF (see module docstring)."""

    name: str
    """Policy-style name: "ace-nbv", "breyer-ig"."""
    label: str
    """What the GUI shows in the scorer dropdown."""
    unit: str
    """What the score means: "max imagined quality" or "voxels"."""

    def score(self, step_key: Any, rec: StepRecord, bbox: Bbox, T_world_cam: NDArray[np.floating],
              start: EpisodeStart | None = None, images: bool = True) -> ScoreResult:
        """Score views ``T_world_cam`` (K, 4, 4) (OpenCV axes) on ``rec``'s TSDF for the target in
        ``bbox``; ``step_key`` identifies the step in caches (e.g. (episode id, step)). ``start``:
        the recording's first message; a scorer of the recording's own policy takes its settings
        from the recorded config (see :func:`recorded_policy_config`). ``images``: also the
        imagined depth (and images) of each view; off, only what the scores need (score all)."""
        ...


def recorded_policy_config(start: EpisodeStart | None, policies: tuple[str, ...]) -> dict[str, Any]:
    """The recorded ``policy_config`` of ``start`` when its policy is one of ``policies``, else {}."""
    if start is None or start.policy not in policies or not isinstance(start.config, dict):
        return {}
    cfg = start.config.get("policy_config")
    return dict(cfg) if isinstance(cfg, dict) else {}


LEARNED_POLICIES = ("ace-nbv", "ace-nbv-no-geo-ray", "ace-nbv-no-nvs")
"""Policies whose score is the model's max imagined quality (the ModelScorer's)."""


def _poses(T_in: NDArray[np.floating]) -> NDArray[np.float64]:
    T: NDArray[np.float64] = np.asarray(T_in, dtype=np.float64)
    T = T[None] if T.shape == (4, 4) else T
    if T.ndim != 3 or T.shape[1:] != (4, 4):
        raise ValueError(f"views must be (K, 4, 4) or (4, 4) poses, got shape {T.shape}")
    return T


class ModelScorer:
    """ACE-NBV imagination (see module docstring).

    model: an ``ACENBVModel`` (default: :func:`acevis.core.model.checkpoint.load_model` of the
    shipped checkpoint, or ``checkpoint``); n_centres: grasp centres per view (the same draw for
    every query on a step, from a generator seeded by ``seed`` + step); map_hw: (h, w) of the
    imagined depth and quality maps. On a recording of a learned policy, ``n_centres``,
    ``centre_sampling`` and the map size are the recorded ones, and the model is the recording's own
    checkpoint when it is one of the shipped ones (found by its SHA-256,
    :mod:`acevis.viewer.checkpoints`; loaded once), else this one with a note saying so. The scores of
    one query still differ from the recorded scores by the draw of centres: :mod:`acevis.viewer.replay`
    reproduces those.
    """

    name = "ace-nbv"
    unit = "max imagined quality"

    def __init__(self, model: Any | None = None, checkpoint: str | Path | None = None, device: str = "cpu",
                 n_centres: int = 512, map_hw: tuple[int, int] = (45, 60), seed: int = 0,
                 label: str | None = None, centre_sampling: str = "auto") -> None:
        if model is None:
            model = load_default_model(checkpoint, device)
        self.model = model.eval()
        self.device = device
        self._models: dict[str, Any] = {}
        """Recordings' own checkpoints loaded so far, by SHA-256."""
        self.n_centres = int(n_centres)
        self.map_hw = map_hw
        self.seed = int(seed)
        self.centre_sampling = centre_sampling
        ck = str(getattr(model, "checkpoint_hash", ""))[:10]
        self.label = label or f"ACE-NBV model{f' ({ck})' if ck else ''}"
        self._features: OrderedDict[Any, Any] = OrderedDict()
        self._lock = threading.Lock()

    def model_for(self, start: EpisodeStart | None = None) -> tuple[Any, str, str]:
        """(model, its checkpoint SHA-256, note) to score a recording with: its own checkpoint when
        a learned policy made it with a shipped one, else this scorer's model (the note says why,
        when the recording named another checkpoint)."""
        own = str(getattr(self.model, "checkpoint_hash", "") or "")
        sha = start.checkpoint_hash if start is not None and start.policy in LEARNED_POLICIES else ""
        if not sha or sha == own:
            return self.model, own, ""
        if sha in self._models:
            return self._models[sha], sha, ""
        from acevis.viewer.checkpoints import recording_checkpoint

        match = recording_checkpoint(sha)
        if match.path is None:
            return self.model, own, match.note
        model = load_default_model(match.path, self.device).eval()
        self._models[sha] = model
        return model, sha, ""

    def _encode(self, step_key: Any, rec: StepRecord, model: Any = None, sha: str = "") -> tuple[Any, bool]:
        from acevis.core.imagine import encode_volume

        model = self.model if model is None else model
        key = (sha, step_key)
        if key in self._features:
            self._features.move_to_end(key)
            return self._features[key], False
        feats = encode_volume(model, rec.tsdf)
        self._features[key] = feats
        while len(self._features) > 8:
            self._features.popitem(last=False)
        return feats, True

    def settings(self, start: EpisodeStart | None = None) -> dict[str, Any]:
        """``n_centres``, ``centre_sampling`` and ``map_hw`` (h, w) for a recording (its own when a
        learned policy made it)."""
        rec = recorded_policy_config(start, LEARNED_POLICIES)
        hw = (int(rec["map_height"]), int(rec["map_width"])) if "map_height" in rec and "map_width" in rec \
            else self.map_hw
        return {"n_centres": int(rec.get("n_centres", self.n_centres)),
                "centre_sampling": str(rec.get("centre_sampling", self.centre_sampling)), "map_hw": hw}

    def prepare(self, step_key: Any, rec: StepRecord, start: EpisodeStart | None = None) -> bool:
        """Encode ``rec``'s TSDF now (e.g. in the background when a step is shown), with the model
        the recording ``start`` is scored with, so the first query on the step pays only the
        decoders; True when it was encoded by this call."""
        with self._lock:
            model, sha, _ = self.model_for(start)
            return self._encode(step_key, rec, model, sha)[1]

    @torch.no_grad()
    def score(self, step_key: Any, rec: StepRecord, bbox: Bbox, T_world_cam: NDArray[np.floating],
              start: EpisodeStart | None = None, images: bool = True) -> ScoreResult:
        from acevis.core.imagine import imagine

        T = _poses(T_world_cam)
        opts = self.settings(start)
        t0 = time.perf_counter()
        with self._lock:
            model, sha, note = self.model_for(start)
            feats, encoded = self._encode(step_key, rec, model, sha)
            t1 = time.perf_counter()
            gen = torch.Generator().manual_seed(self.seed + int(rec.step))
            hw = opts["map_hw"]
            im = imagine(model, feats, bbox, T, rec.observation.intrinsics, n_centres=opts["n_centres"],
                         depth_hw=hw if images else None, map_hw=hw, generator=gen,
                         centre_sampling=opts["centre_sampling"])  # type: ignore[arg-type]
        views = []
        for k in range(len(T)):
            gs = im.grasps(k)
            best = gs.best()
            views.append(ViewResult(T[k], float(im.scores[k]), None if im.depth is None else im.depth[k],
                                    im.quality_maps[k], best, "quality"))
        timings = {"encode": t1 - t0, **{k: v for k, v in im.timings.items() if k != "encode"}}
        return ScoreResult(self.name, views, time.perf_counter() - t0, timings, encoded, [note] if note else [])


class InformationGainScorer:
    """Breyer et al.'s information gain (see module docstring): one ray per ``downsample`` x
    ``downsample`` sensor pixels; None = the policy's default (``BreyerIGConfig.downsample``). On a
    breyer-ig recording the recorded ``downsample`` is used, so its candidates re-score to the
    recorded gains (the computation is deterministic)."""

    name = "breyer-ig"
    unit = "voxels"
    label = "information gain (breyer-ig)"

    def __init__(self, downsample: int | None = None) -> None:
        if downsample is None:
            from acevis.core.policies.breyer import BreyerIGConfig

            downsample = BreyerIGConfig().downsample
        self.downsample = int(downsample)

    def settings(self, start: EpisodeStart | None = None) -> dict[str, Any]:
        """``downsample`` for a recording (its own when breyer-ig made it)."""
        return {"downsample": int(recorded_policy_config(start, ("breyer-ig",)).get("downsample", self.downsample))}

    def score(self, step_key: Any, rec: StepRecord, bbox: Bbox, T_world_cam: NDArray[np.floating],
              start: EpisodeStart | None = None, images: bool = True) -> ScoreResult:
        from acevis.core.information_gain import information_gain

        T = _poses(T_world_cam)
        ds = self.settings(start)["downsample"]
        t0 = time.perf_counter()
        intr: CameraIntrinsics = rec.observation.intrinsics
        small = intr.scaled(max(1, intr.width // ds), max(1, intr.height // ds))
        ig = information_gain(rec.tsdf, bbox, T, small, return_images=images, render_depth=images)
        gains = np.asarray(ig.gain, np.float64)
        views = []
        for k in range(len(T)):
            gimg = None if ig.gain_images is None else ig.gain_images[k]
            # show the per-ray gain scaled to [0, 1] in the quality-map slot, labelled as such
            gmap = None
            if gimg is not None:
                top = float(np.nanmax(gimg)) if np.isfinite(gimg).any() and np.nanmax(gimg) > 0 else 1.0
                gmap = np.where(gimg > 0, gimg / top, np.nan).astype(np.float32)
            views.append(ViewResult(T[k], float(gains[k]), None if ig.depth_images is None else ig.depth_images[k],
                                    gmap, None, "information gain (per ray, scaled)",
                                    {"gain_image": gimg}))
        return ScoreResult(self.name, views, time.perf_counter() - t0, {"information_gain": time.perf_counter() - t0})


def load_default_model(checkpoint: str | Path | None = None, device: str = "cpu") -> Any:
    """The ACE-NBV model from ``checkpoint`` (default: the one shipped with acevis), or
    :class:`ScorerUnavailable` saying why it cannot be loaded."""
    try:
        from acevis.core.model.checkpoint import load_model
    except ImportError as e:
        raise ScorerUnavailable(f"the ACE-NBV model code is not available ({e})") from e
    try:
        return load_model(checkpoint, device=device)
    except Exception as e:  # CheckpointError, FileNotFoundError, torch errors
        raise ScorerUnavailable(f"no usable ACE-NBV checkpoint: {e}") from e


def default_scorers(checkpoint: str | Path | None = None, device: str = "cpu",
                    model: Any | None = None) -> tuple[list[ViewScorer], list[str]]:
    """The scorers that can run here, model first, and a note for each that cannot."""
    scorers: list[ViewScorer] = []
    notes: list[str] = []
    try:
        scorers.append(ModelScorer(model=model, checkpoint=checkpoint, device=device))
    except ScorerUnavailable as e:
        notes.append(f"ace-nbv: {e}")
    try:
        import acevis.core.information_gain  # noqa: F401

        scorers.append(InformationGainScorer())
    except ImportError as e:
        notes.append(f"breyer-ig: information gain is not available ({e})")
    return scorers, notes
