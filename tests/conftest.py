"""Shared fixtures: small analytic scenes rendered without a simulator."""

from __future__ import annotations

import os
import sys

import numpy as np
import pytest

from acevis.core.analytic import render_spheres
from acevis.core.geometry import Bbox, CameraIntrinsics, look_at


def render_sphere_on_plane(
    intr: CameraIntrinsics, T_world_cam: np.ndarray, center: np.ndarray, radius: float, plane_z: float = 0.0
) -> np.ndarray:
    """Exact depth (H, W) float32 metres of a sphere resting above the plane z = plane_z."""
    return render_spheres(intr, T_world_cam, np.asarray(center)[None], np.array([radius]), plane_z)


# fp32 model inference in every test (and the CLIs they start), whatever this CPU's bf16: the
# answers then do not depend on the machine; tests/test_model_precision.py runs bf16 explicitly
os.environ.setdefault("ACEVIS_PRECISION", "fp32")

_SAPIEN_BEFORE = pytest.StashKey[bool]()


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_setup(item: pytest.Item) -> None:
    item.stash[_SAPIEN_BEFORE] = "sapien" in sys.modules


def pytest_runtest_teardown(item: pytest.Item) -> None:
    """A test that starts SAPIEN (in its fixtures or its body) must carry ``@pytest.mark.sim``:
    ``make test-fast`` (``-m "not slow and not browser and not sim"``) leaves those out, and an
    unmarked one would run the simulator there. Checked in this process until the first test imports
    SAPIEN (it stays imported)."""
    if not item.stash.get(_SAPIEN_BEFORE, True) and "sapien" in sys.modules and item.get_closest_marker("sim") is None:
        pytest.fail(f"{item.nodeid} imports SAPIEN but is not marked @pytest.mark.sim", pytrace=False)


@pytest.fixture
def small_camera() -> CameraIntrinsics:
    return CameraIntrinsics.from_fov(160, 120, 42.5)


@pytest.fixture
def sphere_scene():
    """A 4 cm sphere on a table at z = 0; its bbox; a helper to render it."""
    center = np.array([0.5, 0.0, 0.04])
    radius = 0.04
    bbox = Bbox.from_arrays(center - radius, center + radius)

    def render(intr: CameraIntrinsics, T_world_cam: np.ndarray) -> np.ndarray:
        return render_sphere_on_plane(intr, T_world_cam, center, radius)

    return center, radius, bbox, render


@pytest.fixture
def front_pose():
    return look_at([0.2, 0.0, 0.35], [0.5, 0.0, 0.04])


def observed_sphere(eye=(0.2, 0.0, 0.35)):
    """``(bbox, intr, vol, T0)``: a 4 cm sphere at (0.5, 0, 0.04) seen once from ``eye`` at 160x120."""
    from acevis.core.geometry import Bbox, look_at, task_frame_for_bbox
    from acevis.core.tsdf import TSDFVolume

    centre = np.array([0.5, 0.0, 0.04])
    bbox = Bbox.from_arrays(centre - 0.04, centre + 0.04)
    intr = CameraIntrinsics.from_fov(160, 120, 42.5)
    vol = TSDFVolume(task_frame_for_bbox(bbox))
    T0 = look_at(list(eye), centre)
    vol.integrate(render_sphere_on_plane(intr, T0, centre, 0.04), intr, T0)
    return bbox, intr, vol, T0


KERNELS_OFF = "the C kernels are off (no C compiler, or ACEVIS_CKERNEL=0): the torch code is the only path"
"""Why a kernel-against-torch test skips; set-up installs gcc, so CI runs them."""


def skip_without_kernels() -> None:
    """Skip the calling test when :func:`acevis.core.ckernel.kernels` has none to compare."""
    from acevis.core.ckernel import kernels

    if kernels() is None:
        pytest.skip(KERNELS_OFF)
