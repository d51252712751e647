"""Simulator benchmarks: depth rendering (Vulkan/lavapipe and open3d ray casting, 640x480 and
160x120), scene reset, IK, observe, grasp trials with the floating hand and with the arm."""

from __future__ import annotations

import time
from collections import Counter
from functools import partial

import numpy as np

from acevis.bench import BenchOptions, BenchResult, time_call

AREA = "sim"


def _ms(area_name: str, seconds: float, note: str = "") -> BenchResult:
    return BenchResult(AREA, area_name, seconds * 1000.0, "ms", note)


def _top_down_grasps(world, per_object: int, rng: np.random.Generator):
    from acevis.core.grasp import GraspSet, rotation_from_view_angle

    centers, rots = [], []
    for o in world.objects:
        bb = o.bbox()
        for _ in range(per_object):
            c = bb.center.copy()
            c[2] = bb.hi[2] - rng.uniform(0.01, 0.03)
            v = np.array([rng.normal(0, 0.3), rng.normal(0, 0.3), -1.0])
            centers.append(c)
            rots.append(rotation_from_view_angle(v / np.linalg.norm(v), np.asarray(rng.uniform(0, np.pi))))
    n = len(centers)
    return GraspSet(np.array(centers), np.array(rots), np.full(n, 0.08), np.ones(n))


def run(opts: BenchOptions) -> list[BenchResult]:
    from acevis.core.geometry import CameraIntrinsics
    from acevis.core.views import breyer_candidate_views
    from acevis.sim.config import SimConfig
    from acevis.sim.floating import FloatingHandTrials
    from acevis.sim.render_raycast import RaycastDepthRenderer
    from acevis.sim.source import SimSource
    from acevis.sim.targets import initial_camera_pose

    rep = 3 if opts.quick else 20
    out: list[BenchResult] = []
    t0 = time.perf_counter()
    src = SimSource(SimConfig())
    out.append(_ms("SimSource construction (render scene, robot, IK of the initial view)", time.perf_counter() - t0))
    try:
        world = src.world
        cfg = src.config
        t0 = time.perf_counter()
        setup = src.reset(0)
        out.append(_ms("first reset incl. first render (shader compile)", time.perf_counter() - t0))
        T0 = initial_camera_pose(cfg)
        big = cfg.intrinsics
        small = CameraIntrinsics.from_fov(160, 120, cfg.fov_y_deg)
        world.render_depth(T0, small, noise=False)
        if world.renderer_name == "vulkan":
            for intr in (big, small):
                dt = time_call(partial(world.render_depth, T0, intr, noise=False), rep)
                out.append(_ms(f"depth render vulkan {intr.width}x{intr.height}", dt, "per frame, no noise"))
            dt = time_call(lambda: world.render(T0, big, noise=False), rep)
            out.append(_ms("depth + segmentation vulkan 640x480", dt, "per frame"))
        rc = RaycastDepthRenderer()
        meshes = world.mesh_instances()
        for intr in (big, small):
            dt = time_call(partial(rc.render, T0, intr, cfg.near, cfg.far, meshes), rep)
            out.append(_ms(f"depth render raycast {intr.width}x{intr.height}", dt, "per frame, open3d"))
        clean = world.render_depth(T0, noise=False)
        dt = time_call(lambda: world.noise.apply(clean, world.noise_rng), rep)
        out.append(_ms("depth noise model 640x480", dt))

        seeds = iter(range(1, 10_000))
        dt = time_call(lambda: world.reset(next(seeds)), rep, warmup=1)
        out.append(_ms("SimWorld.reset (fresh physics, place, settle)", dt, "median"))
        t_resets = []
        for s in range(100, 100 + (3 if opts.quick else 15)):
            t = time.perf_counter()
            st = src.reset(s)
            t_resets.append(time.perf_counter() - t)
        out.append(_ms("SimSource.reset (scene + target selection, retries)", float(np.median(t_resets)),
                       f"median; max {max(t_resets) * 1000:.0f} ms"))

        views = breyer_candidate_views(st.target_bbox)
        dt = time_call(lambda: src.resolve_views(views), rep)
        reach = src.resolve_views(views).reachable
        out.append(_ms("resolve_views, 16 Breyer candidates", dt, f"{reach.mean() * 100:.0f} percent reachable"))
        out.append(_ms("IK per camera pose (8 rolls max)", dt / len(views)))
        ok_views = src.resolve_views(views).T_world_cam[reach]
        k = iter(range(10_000))
        dt = time_call(lambda: src.observe(ok_views[next(k) % len(ok_views)]), rep)
        out.append(_ms("observe (IK + move + 640x480 noisy depth)", dt, "target < 100 ms"))

        # floating-hand trials on a packed scene
        world.reset(3)
        trials = FloatingHandTrials(world)
        grasps = _top_down_grasps(world, 4 if opts.quick else 8, np.random.default_rng(0))
        res = trials.run(grasps)
        out.append(_ms("floating-hand grasp trial", res.seconds / len(grasps),
                       f"mean of {len(grasps)} on a packed scene; {res.success.mean() * 100:.0f} percent success"))

        # arm execution on a fresh episode each time
        times = []
        outcomes = []
        for s in range(200, 200 + (2 if opts.quick else 6)):
            setup = src.reset(s)
            target = world.object(setup.info["target"])
            g = _top_down_grasps(world, 1, np.random.default_rng(s)).select(np.array([world.objects.index(target)]))
            t = time.perf_counter()
            r = src.execute(g[0])
            times.append(time.perf_counter() - t)
            outcomes.append(r.outcome.value)
        out.append(_ms("arm grasp execution (plan + physics)", float(np.median(times)),
                       f"median; outcomes {dict(Counter(outcomes))}"))
        t = time.perf_counter()
        setup = src.reset(300)
        for T in src.resolve_views(breyer_candidate_views(setup.target_bbox)).T_world_cam[:8]:
            try:
                src.observe(T)
            except Exception:
                pass
        g = _top_down_grasps(world, 1, np.random.default_rng(1))[0]
        src.execute(g)
        out.append(_ms("episode: reset + 8 observes + 1 grasp", time.perf_counter() - t))
        out.append(BenchResult(AREA, "renderer", 1.0 if world.renderer_name == "vulkan" else 0.0, "vulkan?",
                               world.renderer_name))
    finally:
        src.close()
    return out


if __name__ == "__main__":
    for r in run(BenchOptions()):
        print(f"{r.name:60s} {r.value:10.2f} {r.unit:6s} {r.note}")
