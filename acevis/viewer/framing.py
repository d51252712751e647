"""Where the browser's camera starts: a view of the whole episode (the TSDF cube and every camera
position), from the front left, in the part of the page the control panel leaves free, no camera
within 10 cm of the eye. Pure numpy (:func:`frame_scene`, tested without a browser); the app
applies it to every connected client and to the initial camera of new ones (:func:`apply_framing`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

PANEL_SHARE = 0.25
"""Share of the page's width the control panel covers (viser's "large" control width)."""


@dataclass
class Framing:
    """A browser camera: ``position`` looking at ``look_at`` with +z up (world, metres)."""

    position: tuple[float, float, float]
    look_at: tuple[float, float, float]
    up: tuple[float, float, float] = (0.0, 0.0, 1.0)


def frame_scene(centre: NDArray[np.floating], points: NDArray[np.floating], fov_y: float = np.deg2rad(50.0),
                aspect: float = 1.4, direction: NDArray[np.floating] | None = None,
                margin: float = 1.08, panel: float = 0.0) -> Framing:
    """A camera that looks at ``centre`` from ``direction`` (default: front-left, 35 degrees up)
    far enough that every point of ``points`` (N, 3) (the TSDF cube, the episode's cameras)
    lies inside a ``fov_y`` x ``aspect`` view with ``margin``, and no point is nearer than 10 cm
    to the eye (a camera drawn at the eye covers the page). ``panel``: the share of the view's
    width on the right that the control panel covers; the scene is framed in the rest."""
    from acevis.core.geometry import look_at

    c = np.asarray(centre, np.float64)
    d = np.asarray(direction if direction is not None else [-0.55, -0.65, 0.52], np.float64)
    d /= np.linalg.norm(d)
    pts = np.asarray(points, np.float64).reshape(-1, 3)
    tan_y, tan_x = np.tan(0.5 * fov_y), np.tan(0.5 * fov_y) * aspect
    right = np.cross(-d, np.array([0.0, 0.0, 1.0]))
    right /= np.linalg.norm(right)
    # the optical axis is turned right so that the centre shows at u = -panel (mid-way in the free part)
    theta = np.arctan(panel * tan_x)
    axis = np.cos(theta) * -d + np.sin(theta) * right

    def fits(dist: float) -> bool:
        eye = c + dist * d
        T = look_at(eye, eye + axis)
        cam = (pts - eye) @ T[:3, :3]  # camera frame: x right, y down, z forward
        z = cam[:, 2]
        if len(pts) and np.any(z < 0.1):
            return False
        u, v = cam[:, 0] / z / tan_x, cam[:, 1] / z / tan_y
        return bool(np.all(u >= -1 / margin) and np.all(u <= (1 - 2 * panel) / margin) and np.all(np.abs(v) <= 1 / margin))

    dist = 0.3
    while not fits(dist) and dist < 20.0:
        dist *= 1.04
    eye = c + dist * d
    return Framing(tuple(float(v) for v in eye), tuple(float(v) for v in eye + dist * axis))  # type: ignore[arg-type]


def scene_points(ep: Any) -> NDArray[np.float64]:
    """What the framing must show of an episode: the TSDF cube's corners and every camera position."""
    pts: list[NDArray[np.float64]] = []
    if ep.steps:
        snap = ep.steps[0].tsdf
        corners = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)], np.float64) * snap.size
        pts.append(corners @ snap.T_world_task[:3, :3].T + snap.T_world_task[:3, 3])
        pts.append(np.stack([s.observation.T_world_cam[:3, 3] for s in ep.steps]))
        for s in ep.steps:
            if s.candidates:
                pts.append(np.stack([c.T_world_cam[:3, 3] for c in s.candidates]))
    elif ep.start is not None:
        b = ep.start.setup.target_bbox
        pts.append(np.stack([b.lo, b.hi]))
        pts.append(ep.start.setup.T_world_cam0[None, :3, 3])
    return np.concatenate(pts) if pts else np.zeros((0, 3))


def apply_framing(server: Any, centre: NDArray[np.floating], points: NDArray[np.floating]) -> None:
    """Point ``server``'s initial camera and every connected client's camera at ``points`` around
    ``centre`` (each client with its own field of view and aspect ratio)."""
    f = frame_scene(centre, points, fov_y=float(server.initial_camera.fov), panel=PANEL_SHARE)
    server.initial_camera.position, server.initial_camera.look_at = f.position, f.look_at
    for client in server.get_clients().values():
        cam = client.camera
        f = frame_scene(centre, points, fov_y=float(cam.fov), aspect=float(cam.aspect or 1.4), panel=PANEL_SHARE)
        cam.position, cam.look_at, cam.up_direction = f.position, f.look_at, f.up
