"""acevis.viewer: the Viser web app that replays episodes and queries imagined affordances.

Modules, one job each:

* :mod:`~acevis.viewer.app`: :class:`ViewerApp`, the server, its state and the wiring;
* :mod:`~acevis.viewer.episodes`: episodes on screen, loading recordings (:func:`load_recording`);
* :mod:`~acevis.viewer.layers`: the 3D scene layers (TSDF, cloud, cameras, candidates, grasps);
* :mod:`~acevis.viewer.panels`: playback, layer toggles, images, plot, summary;
* :mod:`~acevis.viewer.imagine_panel`: the query view gizmo, "imagine", "score all candidates";
* :mod:`~acevis.viewer.scoring`: the scorer interface (ACE-NBV model, information gain);
* :mod:`~acevis.viewer.live`: :class:`LiveViewer`, the app as a Sink for running episodes;
* :mod:`~acevis.viewer.screenshots`: README screenshots through headless Chromium.

Heavy parts (viser, torch models) load only when used.
"""

from __future__ import annotations

from typing import Any

__all__ = ["LiveViewer", "ViewerApp", "load_recording"]


def __getattr__(name: str) -> Any:
    if name == "ViewerApp":
        from acevis.viewer.app import ViewerApp

        return ViewerApp
    if name == "LiveViewer":
        from acevis.viewer.live import LiveViewer

        return LiveViewer
    if name == "load_recording":
        from acevis.viewer.episodes import load_recording

        return load_recording
    raise AttributeError(f"module 'acevis.viewer' has no attribute {name!r}")
