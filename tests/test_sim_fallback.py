"""Without a Vulkan device SAPIEN raises "failed to find a rendering device": acevis falls back to
ray casting with a warning that says how to fix it (checked in a subprocess that hides the ICDs)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

pytestmark = pytest.mark.sim

SCRIPT = r"""
import json, warnings
import numpy as np
from acevis.core.geometry import look_at
from acevis.sim import SimConfig, SimSource, SimWorld
out = {}
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    src = SimSource(SimConfig(width=160, height=120))
out["warnings"] = [str(w.message) for w in caught if issubclass(w.category, RuntimeWarning)]
out["renderer"] = src.world.renderer_name
setup = src.reset(0)
obs = src.observe(setup.T_world_cam0)
out["finite"] = bool(np.all(np.isfinite(obs.depth)))
out["valid"] = float((obs.depth > 0).mean())
out["table"] = float(src.ground_truth_depth(look_at([0.75, 0.35, 0.5], [0.75, 0.35, 0.0]))[60, 80])
out["target"] = setup.info["target"]
src.close()
try:
    SimWorld(SimConfig(renderer="vulkan"))
    out["vulkan_error"] = ""
except RuntimeError as e:
    out["vulkan_error"] = str(e)
print(json.dumps(out))
"""


def test_no_vulkan_device_falls_back_to_raycasting_with_a_fix_hint():
    env = dict(os.environ, VK_ICD_FILENAMES="/nonexistent/acevis_no_icd.json", VK_DRIVER_FILES="/nonexistent/acevis_no_icd.json")
    proc = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, env=env, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["renderer"] == "raycast"
    assert any("failed to find a rendering device" in w and "scripts/setup.sh" in w
               and "bookworm-backports mesa-vulkan-drivers libvulkan1" in w for w in out["warnings"]), out["warnings"]
    assert out["finite"] and out["valid"] > 0.9 and abs(out["table"] - 0.5) < 2e-3
    assert out["target"].startswith("obj_")
    assert "SimConfig.renderer='vulkan'" in out["vulkan_error"] and "scripts/setup.sh" in out["vulkan_error"]
