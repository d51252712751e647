"""Two episodes side by side in one 3D scene (e.g. two policies on the same seed), with linked step
sliders.

The second episode is drawn by its own :class:`~acevis.viewer.layers.SceneLayers` into a
:class:`PrefixedScene`: every node it adds lands under ``/compare/...``, a frame moved by
``offset`` (world metres), so the same drawing code shows it beside the first without knowing.
The compare panel has its own step slider; with "link the step sliders" on (default), moving
either slider moves the other to the same step (clamped to each episode's length).

Both scenes carry their episode's label in 3D, above their target. Which side of the screen the
second one is on depends on where the browser looks from: :func:`screen_side` works it out from
the camera pose (the panel text says "left" or "right" as the page shows it, and is updated when
the camera moves).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

COMPARE_ROOT = "/compare"
MAIN_TITLE = "/compare_main_title"
"""The 3D label naming the main episode while a comparison is shown (outside every layer)."""
TITLE_HEIGHT = 0.22
"""How far above the target's centre the 3D labels sit (metres)."""


def screen_side(offset: NDArray[np.floating], T_world_cam: NDArray[np.floating] | None) -> str:
    """Where a scene moved by ``offset`` (3,) world metres appears on screen, seen by a camera at
    ``T_world_cam`` (4, 4), OpenCV axes (+x right on screen): ``"right"``, ``"left"``, or
    ``"beside"`` when the camera is unknown or looks along the offset."""
    if T_world_cam is None:
        return "beside"
    right = np.asarray(T_world_cam, np.float64)[:3, 0]
    off = np.asarray(offset, np.float64)
    d = float(right @ off)
    if abs(d) < 0.2 * float(np.linalg.norm(off)):
        return "beside"
    return "right" if d > 0 else "left"


class PrefixedScene:
    """A viser scene API whose ``add_*`` and ``get_handle_by_name`` calls put ``prefix`` before
    every node name; set-up calls that apply to the whole scene (lights, up direction) are no-ops,
    as the main scene has made them already."""

    def __init__(self, scene: Any, prefix: str) -> None:
        self._scene = scene
        self.prefix = prefix.rstrip("/")

    def __getattr__(self, name: str) -> Any:
        attr = getattr(self._scene, name)
        if name.startswith("add_light"):
            return lambda *_a, **_k: None  # the main scene's lights light both episodes
        if name.startswith("add_") or name == "get_handle_by_name":
            def prefixed(node: str, *args: Any, **kwargs: Any) -> Any:
                return attr(self.prefix + node, *args, **kwargs)

            return prefixed
        return attr

    def set_up_direction(self, *_a: Any, **_k: Any) -> None:
        pass

    def configure_default_lights(self, *_a: Any, **_k: Any) -> None:
        pass

    def configure_environment_map(self, *_a: Any, **_k: Any) -> None:
        pass

    def add_grid(self, *_a: Any, **_k: Any) -> None:
        return None  # one ground grid is enough


class _PrefixedServer:
    """What :class:`SceneLayers` reads of a server: its ``scene``, here prefixed."""

    def __init__(self, server: Any, prefix: str) -> None:
        self.scene = PrefixedScene(server.scene, prefix)


class CompareView:
    """The second episode beside the first (see module docstring).

    ``on_link(step)`` is called when the compare slider moves with the link on (the app moves its
    own slider). ``offset``: where the second episode's world origin is drawn (metres). ``server``:
    what to draw with, a viser client handle (its ``scene``, and its ``camera`` for the side).
    """

    def __init__(self, server: Any, gui: Any, on_link: Callable[[int], None],
                 offset: tuple[float, float, float] = (0.0, 0.75, 0.0), max_grasps: int = 25) -> None:
        from acevis.viewer.layers import SceneLayers

        self.server = server
        self.offset = np.asarray(offset, np.float64)
        self.root = server.scene.add_frame(COMPARE_ROOT, show_axes=False, position=tuple(self.offset),
                                           visible=False)
        self.layers = SceneLayers(_PrefixedServer(server, COMPARE_ROOT), max_grasps=max_grasps)  # type: ignore[arg-type]
        self.on_link = on_link
        self.episode: Any = None
        self.step = 0
        with gui.add_folder("compare side by side", expand_by_default=True):
            self.text = gui.add_markdown("*no second episode: open one from the Evaluation tab "
                                         "(compare on this seed) or pass two recordings*")
            self.slider = gui.add_slider("compare step", min=0, max=1, step=1, initial_value=0, disabled=True,
                                         hint="the step of the compared episode (labelled in 3D)")
            self.link = gui.add_checkbox("link the step sliders", initial_value=True,
                                         hint="moving one slider moves the other to the same step")
            self.close_btn = gui.add_button("close the comparison", icon="x", visible=False)
        self.slider.on_update(self._on_slider)
        self.close_btn.on_click(lambda _e: self.close())
        self._label: Any = None
        self._main_label: Any = None
        self._side_shown = ""
        self.main: Any = None

    @property
    def active(self) -> bool:
        return self.episode is not None

    def show(self, ep: Any, step: int = 0, main: Any = None) -> None:
        """Draw ``ep`` beside the main episode ``main``, at ``step`` (:attr:`active` once it is
        drawn); both get their label in 3D."""
        self.root.visible = True
        self.layers.show_episode(ep)
        n = max(ep.n_steps, 1)
        self.slider.max = max(n - 1, 1)
        self.slider.disabled = n <= 1
        self.close_btn.visible = True
        if ep.start is not None:
            c = ep.start.setup.target_bbox.center
            self._label = self.server.scene.add_label(
                f"{COMPARE_ROOT}/title", f"compared: {ep.label}",
                position=tuple(np.asarray(c) + np.array([0.0, 0.0, TITLE_HEIGHT])), font_screen_scale=0.9)
        self.main = main
        if main is not None and main.start is not None:
            c = main.start.setup.target_bbox.center
            self._main_label = self.server.scene.add_label(
                MAIN_TITLE, f"main: {main.label}", position=tuple(np.asarray(c) + np.array([0.0, 0.0, TITLE_HEIGHT])),
                font_screen_scale=0.9)
        self.episode = ep
        self.set_step(step)

    @property
    def side(self) -> str:
        """Where the compared episode is on this browser's screen (see :func:`screen_side`)."""
        return screen_side(self.offset, self.camera_pose())

    def camera_pose(self) -> NDArray[np.float64] | None:
        """This browser's camera ``T_world_cam`` (4, 4) (None: not known yet, or no browser)."""
        cam = getattr(self.server, "camera", None)
        if cam is None:
            return None
        try:
            from acevis.viewer.shapes import viser_to_pose

            return viser_to_pose(np.asarray(cam.wxyz), np.asarray(cam.position))
        except AssertionError:  # no camera message from the browser yet
            return None

    def set_step(self, i: int) -> None:
        """Show step ``i`` (clamped) of the compared episode."""
        if self.episode is None or not self.episode.steps:
            return
        i = max(0, min(int(i), self.episode.n_steps - 1))
        self.step = i
        if int(self.slider.value) != i:
            self.slider.value = i
        self.layers.show_step(self.episode, i)
        self.describe()

    def describe(self) -> None:
        """The panel's line on the compared episode, naming the side it is drawn on."""
        if self.episode is None or not self.episode.steps:
            return
        i = self.step
        rec = self.episode.steps[i]
        side = self.side
        where = f"{side}" if side != "beside" else "beside the main one"
        self.text.content = (f"{where}: **{self.episode.label}** (labelled in 3D) · step **{i}** of "
                             f"0–{self.episode.n_steps - 1} · best quality {rec.best_quality:.3f} · "
                             f"`{rec.stop_reason.value}`"
                             + (f" · outcome **{self.episode.end.outcome.value}**"
                                if self.episode.end is not None and i == self.episode.n_steps - 1 else ""))
        self._side_shown = side

    def camera_moved(self) -> None:
        """The browser's camera moved: say the side again when it changed."""
        if self.active and self.side != self._side_shown:
            self.describe()

    def follow(self, main_step: int) -> None:
        """The main slider moved to ``main_step``: follow it when linked."""
        if self.active and bool(self.link.value) and main_step != self.step:
            self.set_step(main_step)

    def _on_slider(self, _event: Any) -> None:
        i = int(self.slider.value)
        if not self.active or i == self.step:
            return
        self.set_step(i)
        if bool(self.link.value):
            self.on_link(i)

    def close(self) -> None:
        """Remove the second episode from the scene."""
        self.episode = None
        self.layers.clear()
        self.root.visible = False
        for lab in (self._label, self._main_label):
            if lab is not None:
                lab.remove()
        self._label = self._main_label = None
        self.close_btn.visible = False
        self.slider.disabled = True
        self.text.content = "*comparison closed*"

    def scene_offset(self) -> NDArray[np.float64]:
        return self.offset.copy()
