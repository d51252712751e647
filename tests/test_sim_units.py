"""Simulator pieces that need no SAPIEN: config validation, clutter layouts, shapes, noise, assets."""

from __future__ import annotations

import argparse
import re

import numpy as np
import pytest

from acevis.config import add_config_arguments, config_from_args
from acevis.sim.assets import PANDA_DIR, PANDA_HAND_URDF, PANDA_URDF, urdf_without_visuals
from acevis.sim.clutter import PLACEMENT_GAP, polygons_overlap, sample_packed_layout
from acevis.sim.config import SimConfig
from acevis.sim.hand import FINGER_JOINT_Z, PAD_Z_RANGE, PALM_BOTTOM_Z, SIM_GRIPPER
from acevis.sim.noise import DepthNoise
from acevis.sim.robot import roll_sequence
from acevis.sim.shapes import make_box, make_cylinder, min_polygon_width, sample_shape


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"width": 0}, "width"),
        ({"renderer": "opengl"}, "renderer"),
        ({"noise_dropout": 1.5}, "noise_dropout"),
        ({"min_objects": 9, "max_objects": 5}, "min_objects"),
        ({"near": 2.0, "far": 1.0}, "near"),
        ({"workspace_center": (0.4,)}, "workspace_center"),
        ({"fov_y_deg": 0.0}, "fov_y_deg"),
    ],
)
def test_bad_config_value_names_the_field(changes, field):
    with pytest.raises(ValueError, match=rf"SimConfig\.{field}"):
        SimConfig(**changes)


def test_config_round_trips_through_the_cli():
    p = argparse.ArgumentParser()
    add_config_arguments(p, SimConfig, prefix="sim-")
    args = p.parse_args(["--sim-width", "160", "--sim-height", "120", "--no-sim-noise", "--sim-renderer", "raycast",
                         "--sim-workspace-center", "0.5,0.1"])
    cfg = config_from_args(SimConfig, args, prefix="sim-")
    assert (cfg.width, cfg.height, cfg.noise, cfg.renderer) == (160, 120, False, "raycast")
    assert cfg.workspace_center == (0.5, 0.1)
    assert cfg.intrinsics.width == 160 and abs(np.rad2deg(cfg.intrinsics.fov_y) - 42.5) < 1e-9
    help_text = p.format_help()
    assert "--sim-noise-sigma-z2" in help_text and "stereo camera" in help_text


def test_min_target_pixels_scale_with_resolution():
    assert SimConfig().min_target_pixels_scaled == SimConfig().min_target_pixels
    assert SimConfig(width=160, height=120, min_target_pixels=320).min_target_pixels_scaled == 20


def test_packed_layout_is_seeded_inside_and_without_overlap():
    center, size = np.array([0.4, 0.0]), 0.30
    a = sample_packed_layout(np.random.default_rng(3), 8, center, size)
    b = sample_packed_layout(np.random.default_rng(3), 8, center, size)
    c = sample_packed_layout(np.random.default_rng(4), 8, center, size)
    assert [p.name for p in a] == [p.name for p in b]
    assert all(np.array_equal(p.xy, q.xy) and p.yaw == q.yaw for p, q in zip(a, b, strict=True))
    assert not all(np.array_equal(p.xy, q.xy) for p, q in zip(a, c, strict=False))
    assert len(a) >= 5
    for i, p in enumerate(a):
        fp = p.world_footprint()
        assert np.all(fp >= center - size / 2 - 1e-9) and np.all(fp <= center + size / 2 + 1e-9)
        for q in a[i + 1:]:
            assert not polygons_overlap(fp, q.world_footprint(), PLACEMENT_GAP * 0.99)


def test_polygon_overlap_test():
    sq = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], dtype=float)
    assert polygons_overlap(sq, sq + 0.5)
    assert not polygons_overlap(sq, sq + [1.1, 0])
    assert polygons_overlap(sq, sq + [1.05, 0], gap=0.1)


def test_shapes_are_graspable_and_closed():
    rng = np.random.default_rng(0)
    shapes = [sample_shape(rng) for _ in range(60)]
    assert {s.kind for s in shapes} == {"box", "cylinder", "hull"}
    assert np.mean([s.min_width < 0.07 for s in shapes]) > 0.9
    for s in shapes:
        lo, hi = s.vertices.min(0), s.vertices.max(0)
        assert np.allclose(lo + hi, 0, atol=1e-6)  # frame at the bbox centre
        assert abs((hi - lo)[2] - s.height) < 1e-6 and 0.04 <= s.height <= 0.12
        # closed, outward mesh: divergence theorem gives a positive volume
        v, f = s.vertices.astype(float), s.faces
        vol = np.sum(np.einsum("ij,ij->i", v[f[:, 0]], np.cross(v[f[:, 1]], v[f[:, 2]]))) / 6
        assert vol > 0
    box = make_box(np.array([0.04, 0.06, 0.1]))
    assert abs(box.min_width - 0.04) < 1e-9 and len(box.faces) == 12
    cyl = make_cylinder(0.02, 0.08)
    assert abs(min_polygon_width(cyl.footprint) - 0.04) < 1e-3


def test_noise_model_statistics_and_seed():
    depth = np.full((200, 200), 1.0, np.float32)
    depth[:10] = 0.0
    noise = DepthNoise(sigma=0.001, sigma_z2=0.002, dropout=0.05)
    a = noise.apply(depth, np.random.default_rng(1))
    b = noise.apply(depth, np.random.default_rng(1))
    assert np.array_equal(a, b) and a.dtype == np.float32
    assert np.all(a[:10] == 0)
    valid = a[10:] > 0
    assert abs(1 - valid.mean() - 0.05) < 0.01
    assert abs(np.std(a[10:][valid] - 1.0) - 0.003) < 3e-4
    far = noise.apply(np.full((100, 100), 2.0, np.float32), np.random.default_rng(2))
    assert np.std(far[far > 0] - 2.0) > 2.5 * np.std(a[10:][valid] - 1.0)  # grows with z^2


def test_roll_sequence_nearest_first():
    r = roll_sequence(8)
    assert len(r) == 8 and r[0] == 0.0
    assert np.allclose(np.abs(r[1:3]), np.pi / 4) and np.isclose(np.max(np.abs(r)), np.pi)
    assert len(np.unique(np.round(np.mod(r, 2 * np.pi), 9))) == 8


def _obj_vertices(name: str) -> np.ndarray:
    lines = (PANDA_DIR / "meshes" / name).read_text().splitlines()
    return np.array([[float(x) for x in ln.split()[1:4]] for ln in lines if ln.startswith("v ")])


def test_assets_ship_with_licence_and_small():
    assert "Apache License" in (PANDA_DIR / "LICENSE.txt").read_text()
    assert "pybullet" in (PANDA_DIR / "ATTRIBUTION.md").read_text()
    total = sum(p.stat().st_size for p in PANDA_DIR.rglob("*") if p.is_file())
    assert total < 1_000_000
    for urdf in (PANDA_URDF, PANDA_HAND_URDF):
        for mesh in re.findall(r'filename="([^"]+)"', urdf.read_text()):
            assert (PANDA_DIR / mesh).is_file(), mesh
        stripped = urdf_without_visuals(urdf).read_text()
        assert "<visual>" not in stripped and "<collision>" in stripped


def test_measured_gripper_geometry_matches_the_meshes():
    finger = _obj_vertices("finger.obj")
    hand = _obj_vertices("hand.obj")
    assert f'xyz="0 0 {FINGER_JOINT_Z}"' in PANDA_URDF.read_text()
    tip = FINGER_JOINT_Z + finger[:, 2].max()
    pad = finger[finger[:, 1] < 1e-3]  # the inner face at the finger joint's y
    pad_z = FINGER_JOINT_Z + pad[:, 2]
    assert abs(pad_z.min() - PAD_Z_RANGE[0]) < 5e-4 and abs(pad_z.max() - PAD_Z_RANGE[1]) < 5e-4
    assert abs(SIM_GRIPPER.hand_to_grasp - np.mean(PAD_Z_RANGE)) < 1e-3
    assert abs(SIM_GRIPPER.tip_offset - (tip - SIM_GRIPPER.hand_to_grasp)) < 5e-4
    assert abs(hand[:, 2].max() - PALM_BOTTOM_Z) < 5e-4
    assert abs(SIM_GRIPPER.finger_root_z - (PALM_BOTTOM_Z - SIM_GRIPPER.hand_to_grasp)) < 5e-4
    assert np.allclose(SIM_GRIPPER.palm_size, hand.max(0) - hand.min(0), atol=1e-3)
    assert abs(SIM_GRIPPER.finger_width - (pad[:, 0].max() - pad[:, 0].min())) < 1e-3
