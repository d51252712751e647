"""GUI panels of the replay: playback, layer toggles (with the layers' colour legends), the
selected view's images (with theirs) and the episode summary. Each panel only builds and fills
widgets; the app wires the callbacks (:mod:`acevis.viewer.app`). The plots are in
:mod:`acevis.viewer.plots`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from acevis.core.records import CandidateView, StepRecord
from acevis.viewer import colormaps as cm
from acevis.viewer import legends
from acevis.viewer.episodes import ViewerEpisode
from acevis.viewer.layers import LAYERS, SceneLayers

IMAGE_HEIGHT = 180
"""Images in the panel are upscaled (nearest) to at least this many rows."""
NONE_OPTION = "(none)"


def decimate(img: NDArray, max_rows: int) -> NDArray:
    """Every n-th row and column so that ``img`` has at most ``max_rows`` rows (bandwidth)."""
    f = int(np.ceil(img.shape[0] / max_rows)) if img.shape[0] > max_rows else 1
    return img[::f, ::f]


def tsdf_depth(rec: StepRecord, T_world_cam: NDArray[np.float64], width: int = 64) -> NDArray[np.float32] | None:
    """Depth ``(h, w)`` float32 metres of the step's fused TSDF seen from ``T_world_cam`` (ray-cast,
    the camera's intrinsics scaled to ``width``), or None when ray casting is unavailable."""
    try:
        from acevis.core.raycast import raycast
    except ImportError:
        return None
    intr = rec.observation.intrinsics
    small = intr.scaled(width, max(1, round(width * intr.height / intr.width)))
    return raycast(rec.tsdf, T_world_cam, small).depth_numpy()[0]


class PlaybackPanel:
    """Recording picker, step slider, play/pause and speed."""

    def __init__(self, gui: Any, labels: list[str]) -> None:
        self.gui = gui
        self.recording = gui.add_dropdown("recording", labels or ["(no recording)"],
                                          initial_value=(labels or ["(no recording)"])[0],
                                          hint="the loaded recordings; pick one to replay")
        self.recording.visible = len(labels) > 1
        self.step = gui.add_slider("step", min=0, max=1, step=1, initial_value=0,
                                   hint="the step (view) of the episode shown")
        self.step_text = gui.add_markdown("")
        self.play_folder = gui.add_folder("play", expand_by_default=True)
        with self.play_folder:
            self.play = gui.add_button("play", icon="player-play", hint="step through the episode")
            self.fps = gui.add_slider("steps per second", min=0.25, max=4.0, step=0.25, initial_value=1.0)
            self.follow = gui.add_checkbox("follow the live run", initial_value=True, visible=False,
                                           hint="jump to each new step as the running episode produces it")

    def set_range(self, n_steps: int) -> None:
        """Steps 0..n-1; with one step there is nothing to slide: the slider is hidden (a slider
        0..1 would promise a step that does not exist; the status line says "step 0 of 0–0")."""
        n = max(int(n_steps), 1)
        self.step.max = max(n - 1, 1)
        self.step.visible = n > 1
        self.step.marks = tuple((i, str(i)) for i in range(n)) if n <= 12 else None

    def show_controls(self, on: bool) -> None:
        """Show (or, with no episode, hide) the step slider, play button and speed."""
        self.play.visible = self.fps.visible = self.play_folder.visible = on
        if not on:
            self.step.visible = False

    def set_playing(self, playing: bool) -> None:
        self.play.label = "pause" if playing else "play"
        self.play.icon = "player-pause" if playing else "player-play"


class LayersPanel:
    """One checkbox per scene layer."""

    def __init__(self, gui: Any, layers: SceneLayers, max_grasps: int) -> None:
        self.boxes: dict[str, Any] = {}
        for layer in LAYERS:
            box = gui.add_checkbox(layer.label, initial_value=layer.default, hint=layer.hint)
            box.on_update(_toggle(layers, layer.name, box))
            self.boxes[layer.name] = box
        self.n_grasps = gui.add_slider("grasps shown", min=1, max=200, step=1, initial_value=max_grasps,
                                       hint="the best N predicted grasps are drawn")
        gui.add_image(legends.grasp_bar(), label="grasp colours", format="png")
        gui.add_markdown("predicted grasps: quality 0 (left, red) .. 1 (right, green); best grasp cyan; "
                         "executed grasp green = success, red = failure")
        gui.add_image(legends.voxel_bar(), label="voxel colours", format="png")
        lo, hi = legends.VOXEL_TSDF_RANGE
        gui.add_markdown(f"near-surface voxels: tsdf {lo:g} (left, just behind the surface) .. {hi:g} "
                         "(right, in front of it), in truncation units")


def _toggle(layers: SceneLayers, name: str, box: Any) -> Callable[[Any], None]:
    def cb(_event: Any) -> None:
        layers.set_visible(name, bool(box.value))

    return cb


def candidate_options(rec: StepRecord) -> list[str]:
    """Dropdown entries for a step's candidates: ``"3 · 0.812 · chosen"``."""
    opts = [NONE_OPTION]
    for k, c in enumerate(rec.candidates):
        tags = [f"{k}", f"{c.score:.3g}"]
        if k == rec.chosen:
            tags.append("chosen")
        if not c.reachable:
            tags.append("unreachable")
        opts.append(" · ".join(tags))
    return opts


def option_index(option: str) -> int | None:
    """Candidate index of a dropdown entry (None for "(none)")."""
    if option == NONE_OPTION or not option:
        return None
    try:
        return int(option.split(" · ", 1)[0])
    except ValueError:
        return None


class ViewsPanel:
    """The real depth of the step, and the imagined depth and quality map of one candidate."""

    def __init__(self, gui: Any) -> None:
        self.candidate = gui.add_dropdown("candidate", [NONE_OPTION], initial_value=NONE_OPTION,
                                          hint="pick a candidate view (or click its frustum in the scene)")
        self.caption = gui.add_markdown("")
        blank = cm.placeholder(60, 80)
        self.real = gui.add_image(cm.upscale(blank, IMAGE_HEIGHT), label="real depth (this step)", format="png")
        self.imagined = gui.add_image(cm.upscale(blank, IMAGE_HEIGHT), label="imagined depth (candidate)", format="png")
        self.depth_bar = gui.add_image(legends.depth_bar(0.3, 0.8), label="depth colours", format="png")
        self.depth_text = gui.add_markdown("")
        self.quality = gui.add_image(cm.upscale(blank, IMAGE_HEIGHT), label="quality map (candidate)", format="png")
        self.quality_bar = gui.add_image(legends.quality_map_bar(), label="quality colours", format="png")
        self.quality_text = gui.add_markdown("")
        self.colorbar = gui.add_image(legends.score_bar(), label="candidate score", format="png")
        self.colorbar_text = gui.add_markdown("")
        self.shown: dict[str, Any] = {}
        self._raycasts: dict[tuple[int, int | None], NDArray[np.float32] | None] = {}
        """TSDF ray-casts of candidates without imagined depth, by (id of the step record, candidate)."""

    def show(self, rec: StepRecord, selected: int | None, policy: str | None = None,
             recoloured: tuple[NDArray[np.float64], str] | None = None) -> None:
        """Fill the images for step ``rec`` and candidate ``selected`` (None: the chosen one);
        ``policy`` names the unit of the candidate scores; ``recoloured``: (scores, what) when the
        frustums show re-scored values instead of the recorded ones."""
        obs = rec.observation
        k = selected if selected is not None else rec.chosen
        cand: CandidateView | None = rec.candidates[k] if k is not None and 0 <= k < len(rec.candidates) else None
        imagined = cand.imagined_depth if cand is not None else None
        raycast = False
        if cand is not None and imagined is None:
            key = (id(rec), k)
            if key not in self._raycasts:
                self._raycasts[key] = tsdf_depth(rec, cand.T_world_cam)
                while len(self._raycasts) > 64:
                    self._raycasts.pop(next(iter(self._raycasts)))
            imagined, raycast = self._raycasts[key], True
        near, far = cm.depth_range(obs.depth, imagined)
        self.real.image = cm.depth_rgb(decimate(obs.depth, 2 * IMAGE_HEIGHT), near, far, IMAGE_HEIGHT)
        self.shown = {"step": rec.step, "candidate": k, "real_shape": tuple(obs.depth.shape)}
        lines = []
        if cand is None:
            self.imagined.image = cm.upscale(cm.placeholder(), IMAGE_HEIGHT)
            self.quality.image = cm.upscale(cm.placeholder(), IMAGE_HEIGHT)
            lines.append("no candidate views at this step (the loop stopped here)" if not rec.candidates
                         else "pick a candidate view")
        else:
            if imagined is not None:
                self.imagined.image = cm.depth_rgb(imagined, near, far, IMAGE_HEIGHT)
            else:
                self.imagined.image = cm.upscale(cm.placeholder(), IMAGE_HEIGHT)
            qmap = cand.quality_map
            map_kind = "quality"
            if qmap is None and isinstance(cand.extras.get("gain_image"), np.ndarray):
                g = np.asarray(cand.extras["gain_image"], np.float32)
                top = float(g.max()) if g.size and g.max() > 0 else 1.0
                qmap, map_kind = np.where(g > 0, g / top, np.nan).astype(np.float32), "information gain per ray (scaled)"
            if qmap is not None:
                box = legends.target_crop(qmap)
                self.quality.image = cm.quality_rgb(legends.crop(qmap, box), IMAGE_HEIGHT)
                self.quality_text.content = f"{map_kind} 0 .. 1 · {box.describe()} · dark grey: nothing projects there"
            else:
                self.quality.image = cm.upscale(cm.placeholder(), IMAGE_HEIGHT)
                self.quality_text.content = ""
            tag = " (chosen)" if k == rec.chosen else ""
            lines.append(f"**view {k}{tag}** · score **{cand.score:.4g}** ({legends.score_unit(policy)})"
                         + ("" if cand.reachable else " · unreachable"))
            if raycast:
                lines.append("this policy imagines no depth: shown is the fused TSDF ray-cast from the view")
            if qmap is None:
                lines.append("no quality map for this policy")
            self.shown.update(imagined=imagined is not None and not raycast, raycast=raycast,
                              quality_map=qmap is not None, score=cand.score)
        self.depth_bar.image = legends.depth_bar(near, far)
        self.depth_text.content = legends.range_caption(near, far, "m (both depth images; dark grey = no return)")
        self.caption.content = "  \n".join(lines)
        if rec.candidates:
            s = np.array([c.score for c in rec.candidates]) if recoloured is None else recoloured[0]
            r = np.array([c.reachable for c in rec.candidates])
            lo, hi = cm.score_range(s, r)
            what = "recorded score" if recoloured is None else recoloured[1]
            self.colorbar_text.content = (f"frustum colours: {what} {legends.range_caption(lo, hi, '')} · "
                                          f"{legends.score_unit(policy)} · magenta = chosen, grey = unreachable · "
                                          "deep blue (larger) = the Imagine tab's query camera")
        else:
            self.colorbar_text.content = "no candidates at this step"


ELSEWHERE = (
    "**Where to look.** Both apps: the 3D scene, every step's stage timings, candidate scores, grasp "
    "counts and best quality over the steps (Rerun: the time-series views; here: the Plot tab), the "
    "recorded configuration (Rerun: the `/episode` document; here: below), the chosen view's imagined "
    "depth and quality map. **Only in Rerun** (`rerun episode.rrd`): every candidate's imagined depth "
    "and quality map side by side over time, when the run was recorded with candidate images "
    "(RerunSink candidate_images=True). **Only here**: any candidate's maps on demand (Views tab: pick "
    "a candidate), breyer-ig's per-ray information-gain image (Views tab, a breyer-ig candidate: "
    "Rerun does not log it), imagining from any view and re-scoring the candidates with the "
    "recording's own policy and config (Imagine tab).")


class SummaryPanel:
    """Policy, seed, outcome, views, times (one markdown block), the recorded configuration and
    where to find what this app does not show."""

    def __init__(self, gui: Any) -> None:
        self.md = gui.add_markdown("")
        with gui.add_folder("recorded configuration", expand_by_default=False):
            self.config = gui.add_markdown("")
        gui.add_markdown(ELSEWHERE)

    def show(self, ep: ViewerEpisode) -> None:
        self.md.content = summary_markdown(ep)
        self.config.content = config_markdown(ep)


def config_markdown(ep: ViewerEpisode) -> str:
    """The recording's run configuration (``EpisodeStart.config``) as indented JSON."""
    import json

    if ep.start is None or not ep.start.config:
        return "*no configuration recorded*"
    return "```\n" + json.dumps(ep.start.config, indent=1, default=str, sort_keys=True) + "\n```"


def summary_markdown(ep: ViewerEpisode) -> str:
    """The episode summary shown in the Episode tab."""
    rows: list[tuple[str, str]] = []
    st, end = ep.start, ep.end
    if st is not None:
        rows += [("policy", f"`{st.policy}`"), ("seed", str(st.setup.seed)), ("source", st.source),
                 ("episode", f"`{st.episode_id}`")]
        if st.checkpoint_hash:
            rows.append(("checkpoint", f"`{st.checkpoint_hash[:12]}`"))
        if st.git_commit:
            rows.append(("commit", f"`{st.git_commit[:10]}`"))
        b = st.setup.target_bbox
        rows.append(("target bbox", f"{np.round(b.lo, 3).tolist()} .. {np.round(b.hi, 3).tolist()} m"))
        rows.append(("scene objects", str(len(st.setup.scene)) if st.setup.scene else "none recorded"))
    if end is not None:
        rows += [("outcome", f"**{end.outcome.value.replace('_', ' ')}**"), ("views", str(end.n_views)),
                 ("stop reason", f"`{end.stop_reason.value}`"),
                 ("best quality", f"{end.info.get('best_quality', 0.0):.3f}"),
                 ("planning time", f"{end.planning_time:.2f} s"), ("episode time", f"{end.total_time:.2f} s")]
    else:
        rows.append(("outcome", "running ..." if ep.live else "not recorded (the run ended early)"))
        rows.append(("views so far", str(ep.n_steps)))
    if ep.steps:
        t = np.array([s.timings.get("step", np.nan) for s in ep.steps], np.float64)
        if np.isfinite(t).any():
            rows.append(("step time", f"median {1e3 * float(np.nanmedian(t)):.0f} ms"))
    if ep.path is not None:
        rows.append(("file", f"`{ep.path}`"))
    body = "\n".join(f"| {k} | {v} |" for k, v in rows)
    warn = f"\n\n**warning:** {ep.problem}" if ep.problem else ""
    return f"| | |\n|---|---|\n{body}{warn}"
