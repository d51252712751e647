"""Exact, format-neutral (de)serialisation of the episode data model.

Every message (:class:`EpisodeStart`, :class:`StepRecord`, :class:`EpisodeEnd`) becomes a pair
``(doc, arrays)``: ``doc`` is a JSON-able dict (floats round-trip exactly through Python's
``json``, which writes ``repr``; NaN/inf are written as ``NaN``/``Infinity``) and ``arrays`` a list
of numpy arrays that ``doc`` refers to as ``{"__nd__": index}``. Arrays keep their dtype and shape
bit for bit. The MCAP writer stores ``doc`` as a JSON string and each array as an ``NdArray``
protobuf message (:mod:`acevis.record.proto`); the reader inverts it here.

Free-form values (``info``, ``extras``, ``config``) round-trip as: JSON types as themselves,
numpy arrays and numpy scalars exactly (dtype kept), torch tensors as numpy arrays, tuples as
tuples, enums as their value, anything else as its ``repr`` string (logged once as a warning).

The big per-step arrays (the full-resolution depth image and the TSDF grid and weights) are not in
``doc``: the MCAP file carries them once, in its standard RawImage and VoxelGrid messages, and the
step doc points at them (``depth_ref``/``tsdf_ref``: topic and message index).
"""

from __future__ import annotations

import enum
import logging
from typing import Any

import numpy as np
from numpy.typing import NDArray

from acevis.core.geometry import Bbox, CameraIntrinsics
from acevis.core.grasp import Grasp, GraspSet
from acevis.core.records import (
    CandidateView,
    EpisodeEnd,
    EpisodeSetup,
    EpisodeStart,
    GraspOutcome,
    Observation,
    SceneObject,
    StepRecord,
    StopReason,
)
from acevis.core.tsdf import TSDFSnapshot

log = logging.getLogger(__name__)

FORMAT_VERSION = 1
"""Bumped whenever the layout of the docs changes; readers check it."""

_ND = "__nd__"
_NP = "__np__"
_TUPLE = "__tuple__"
_DICT = "__dict__"  # a dict whose keys are not all str, or that uses one of our marker keys
_MARKERS = {_ND, _NP, _TUPLE, _DICT}


class RecordFormatError(ValueError):
    """A recording whose contents do not decode into the data model (names what is wrong)."""


def pack_value(value: Any, arrays: list[NDArray[Any]], where: str = "value") -> Any:
    """A JSON-able form of ``value``; numpy arrays are appended to ``arrays`` and referenced."""
    if isinstance(value, np.generic):
        if isinstance(value, np.bool_ | np.integer | np.floating):
            return {_NP: value.dtype.str, "v": value.item()}
        return _fallback(value, where)
    if isinstance(value, enum.Enum):
        return pack_value(value.value, arrays, where)
    if value is None or isinstance(value, bool | int | float | str):
        return value
    if isinstance(value, np.ndarray):
        if value.dtype == object:
            return _fallback(value, where)
        arrays.append(np.ascontiguousarray(value))
        return {_ND: len(arrays) - 1}
    if type(value).__module__ == "torch" and hasattr(value, "detach"):  # a torch.Tensor: as its numpy array
        return pack_value(value.detach().cpu().numpy(), arrays, where)
    if isinstance(value, tuple):
        return {_TUPLE: [pack_value(v, arrays, f"{where}[{i}]") for i, v in enumerate(value)]}
    if isinstance(value, list):
        return [pack_value(v, arrays, f"{where}[{i}]") for i, v in enumerate(value)]
    if isinstance(value, dict):
        if all(isinstance(k, str) for k in value) and not (_MARKERS & set(value)):
            return {k: pack_value(v, arrays, f"{where}[{k!r}]") for k, v in value.items()}
        return {_DICT: [[pack_value(k, arrays, where), pack_value(v, arrays, f"{where}[{k!r}]")]
                        for k, v in value.items()]}
    return _fallback(value, where)


_warned: set[str] = set()


def _fallback(value: Any, where: str) -> str:
    key = f"{where}:{type(value).__name__}"
    if key not in _warned:
        _warned.add(key)
        log.warning("%s: %s is not serialisable; recorded as its repr string", where, type(value).__name__)
    return repr(value)


def unpack_value(doc: Any, arrays: list[NDArray[Any]]) -> Any:
    """Inverse of :func:`pack_value`."""
    if isinstance(doc, list):
        return [unpack_value(v, arrays) for v in doc]
    if isinstance(doc, dict):
        if _ND in doc and len(doc) == 1:
            i = int(doc[_ND])
            if not 0 <= i < len(arrays):
                raise RecordFormatError(f"array reference {i} out of range ({len(arrays)} arrays)")
            return arrays[i]
        if _NP in doc and set(doc) == {_NP, "v"}:
            return np.dtype(doc[_NP]).type(doc["v"])
        if _TUPLE in doc and len(doc) == 1:
            return tuple(unpack_value(v, arrays) for v in doc[_TUPLE])
        if _DICT in doc and len(doc) == 1:
            return {_hashable(unpack_value(k, arrays)): unpack_value(v, arrays) for k, v in doc[_DICT]}
        return {k: unpack_value(v, arrays) for k, v in doc.items()}
    return doc


def _hashable(k: Any) -> Any:
    return tuple(k) if isinstance(k, list) else k


# --- data model <-> docs -------------------------------------------------------------------------

def _pose(arrays: list[NDArray[Any]], T: NDArray[np.floating]) -> dict[str, int]:
    arrays.append(np.ascontiguousarray(np.asarray(T)))
    return {_ND: len(arrays) - 1}


def _arr(doc: Any, arrays: list[NDArray[Any]], what: str) -> NDArray[Any]:
    v = unpack_value(doc, arrays)
    if not isinstance(v, np.ndarray):
        raise RecordFormatError(f"{what}: expected an array, got {type(v).__name__}")
    return v


def setup_to_doc(setup: EpisodeSetup, arrays: list[NDArray[Any]]) -> dict[str, Any]:
    return {
        "target_bbox": {"lower": list(setup.target_bbox.lower), "upper": list(setup.target_bbox.upper)},
        "T_world_cam0": _pose(arrays, setup.T_world_cam0),
        "intrinsics": setup.intrinsics.to_dict(),
        "seed": pack_value(setup.seed, arrays, "setup.seed"),
        "scene": [
            {
                "name": o.name,
                "vertices": pack_value(np.asarray(o.vertices), arrays, "scene.vertices"),
                "faces": pack_value(np.asarray(o.faces), arrays, "scene.faces"),
                "T_world_obj": _pose(arrays, o.T_world_obj),
                "is_target": bool(o.is_target),
            }
            for o in setup.scene
        ],
        "T_world_base": _pose(arrays, setup.T_world_base),
        "info": pack_value(setup.info, arrays, "setup.info"),
    }


def setup_from_doc(d: dict[str, Any], arrays: list[NDArray[Any]]) -> EpisodeSetup:
    return EpisodeSetup(
        target_bbox=Bbox(tuple(d["target_bbox"]["lower"]), tuple(d["target_bbox"]["upper"])),  # type: ignore[arg-type]
        T_world_cam0=_arr(d["T_world_cam0"], arrays, "setup.T_world_cam0"),
        intrinsics=CameraIntrinsics.from_dict(d["intrinsics"]),
        seed=unpack_value(d["seed"], arrays),
        scene=[
            SceneObject(
                name=o["name"],
                vertices=_arr(o["vertices"], arrays, "scene.vertices"),
                faces=_arr(o["faces"], arrays, "scene.faces"),
                T_world_obj=_arr(o["T_world_obj"], arrays, "scene.T_world_obj"),
                is_target=bool(o["is_target"]),
            )
            for o in d["scene"]
        ],
        T_world_base=_arr(d["T_world_base"], arrays, "setup.T_world_base"),
        info=unpack_value(d["info"], arrays),
    )


def start_to_doc(msg: EpisodeStart, arrays: list[NDArray[Any]]) -> dict[str, Any]:
    """``(doc, arrays)`` of an :class:`EpisodeStart` (``arrays`` is filled in place)."""
    return {
        "format_version": FORMAT_VERSION,
        "episode_id": msg.episode_id,
        "policy": msg.policy,
        "setup": setup_to_doc(msg.setup, arrays),
        "config": pack_value(msg.config, arrays, "config"),
        "versions": pack_value(msg.versions, arrays, "versions"),
        "checkpoint_hash": msg.checkpoint_hash,
        "git_commit": msg.git_commit,
        "source": msg.source,
    }


def start_from_doc(d: dict[str, Any], arrays: list[NDArray[Any]]) -> EpisodeStart:
    _check_version(d)
    return EpisodeStart(
        episode_id=d["episode_id"],
        policy=d["policy"],
        setup=setup_from_doc(d["setup"], arrays),
        config=unpack_value(d["config"], arrays),
        versions=unpack_value(d["versions"], arrays),
        checkpoint_hash=d["checkpoint_hash"],
        git_commit=d["git_commit"],
        source=d["source"],
    )


def _check_version(d: dict[str, Any]) -> None:
    v = d.get("format_version")
    if v is None or int(v) > FORMAT_VERSION:
        raise RecordFormatError(
            f"recording format version {v!r} is not supported by this acevis (reads <= {FORMAT_VERSION})"
        )


def grasps_to_doc(g: GraspSet, arrays: list[NDArray[Any]]) -> dict[str, Any]:
    return {
        "centers": pack_value(g.centers, arrays),
        "rotations": pack_value(g.rotations, arrays),
        "widths": pack_value(g.widths, arrays),
        "qualities": pack_value(g.qualities, arrays),
        "extras": pack_value(dict(g.extras), arrays, "grasps.extras"),
    }


def grasps_from_doc(d: dict[str, Any], arrays: list[NDArray[Any]]) -> GraspSet:
    return GraspSet(
        _arr(d["centers"], arrays, "grasps.centers"),
        _arr(d["rotations"], arrays, "grasps.rotations"),
        _arr(d["widths"], arrays, "grasps.widths"),
        _arr(d["qualities"], arrays, "grasps.qualities"),
        unpack_value(d["extras"], arrays),
    )


def step_to_doc(rec: StepRecord, arrays: list[NDArray[Any]]) -> dict[str, Any]:
    """The doc of a :class:`StepRecord` without the depth image and TSDF grids (stored apart)."""
    obs, ts = rec.observation, rec.tsdf
    cands = rec.candidates
    return {
        "format_version": FORMAT_VERSION,
        "step": int(rec.step),
        "observation": {
            "intrinsics": obs.intrinsics.to_dict(),
            "T_world_cam": _pose(arrays, obs.T_world_cam),
            "stamp": float(obs.stamp),
            "depth_shape": list(np.shape(obs.depth)),
            "depth_dtype": np.asarray(obs.depth).dtype.str,
        },
        "tsdf": {
            "T_world_task": _pose(arrays, ts.T_world_task),
            "voxel_size": float(ts.voxel_size),
            "trunc_voxels": float(ts.trunc_voxels),
            "shape": list(np.shape(ts.tsdf)),
            "dtype": np.asarray(ts.tsdf).dtype.str,
            "weight_dtype": np.asarray(ts.weight).dtype.str,
        },
        "grasps": grasps_to_doc(rec.grasps, arrays),
        "best_grasp": None if rec.best_grasp is None else int(rec.best_grasp),
        "candidates": {
            "T_world_cam": _pose(arrays, np.stack([c.T_world_cam for c in cands]) if cands else np.zeros((0, 4, 4))),
            "score": [float(c.score) for c in cands],
            "reachable": [bool(c.reachable) for c in cands],
            "imagined_depth": [pack_value(c.imagined_depth, arrays, "imagined_depth") for c in cands],
            "quality_map": [pack_value(c.quality_map, arrays, "quality_map") for c in cands],
            "extras": [pack_value(c.extras, arrays, "candidate.extras") for c in cands],
        },
        "chosen": None if rec.chosen is None else int(rec.chosen),
        "stop_reason": StopReason(rec.stop_reason).value,
        "timings": {str(k): float(v) for k, v in rec.timings.items()},
        "info": pack_value(rec.info, arrays, "step.info"),
    }


def step_from_doc(
    d: dict[str, Any],
    arrays: list[NDArray[Any]],
    depth: NDArray[np.float32],
    tsdf: NDArray[np.float32],
    weight: NDArray[np.float32],
) -> StepRecord:
    """Inverse of :func:`step_to_doc`, given the depth image and TSDF grids read elsewhere."""
    _check_version(d)
    o, t, c = d["observation"], d["tsdf"], d["candidates"]
    Tc = _arr(c["T_world_cam"], arrays, "candidates.T_world_cam")
    n = len(c["score"])
    cands = [
        CandidateView(
            T_world_cam=Tc[i],
            score=c["score"][i],
            reachable=c["reachable"][i],
            imagined_depth=unpack_value(c["imagined_depth"][i], arrays),
            quality_map=unpack_value(c["quality_map"][i], arrays),
            extras=unpack_value(c["extras"][i], arrays),
        )
        for i in range(n)
    ]
    return StepRecord(
        step=int(d["step"]),
        observation=Observation(
            depth=depth,
            intrinsics=CameraIntrinsics.from_dict(o["intrinsics"]),
            T_world_cam=_arr(o["T_world_cam"], arrays, "observation.T_world_cam"),
            stamp=float(o["stamp"]),
        ),
        tsdf=TSDFSnapshot(
            tsdf=tsdf,
            weight=weight,
            T_world_task=_arr(t["T_world_task"], arrays, "tsdf.T_world_task"),
            voxel_size=float(t["voxel_size"]),
            trunc_voxels=float(t["trunc_voxels"]),
        ),
        grasps=grasps_from_doc(d["grasps"], arrays),
        best_grasp=d["best_grasp"],
        candidates=cands,
        chosen=d["chosen"],
        stop_reason=StopReason(d["stop_reason"]),
        timings=dict(d["timings"]),
        info=unpack_value(d["info"], arrays),
    )


def end_to_doc(msg: EpisodeEnd, arrays: list[NDArray[Any]]) -> dict[str, Any]:
    g = msg.executed_grasp
    return {
        "format_version": FORMAT_VERSION,
        "outcome": GraspOutcome(msg.outcome).value,
        "executed_grasp": None if g is None else {
            "pose": _pose(arrays, g.pose), "width": float(g.width), "quality": float(g.quality)},
        "n_views": int(msg.n_views),
        "stop_reason": StopReason(msg.stop_reason).value,
        "planning_time": float(msg.planning_time),
        "total_time": float(msg.total_time),
        "info": pack_value(msg.info, arrays, "end.info"),
    }


def end_from_doc(d: dict[str, Any], arrays: list[NDArray[Any]]) -> EpisodeEnd:
    _check_version(d)
    g = d["executed_grasp"]
    return EpisodeEnd(
        outcome=GraspOutcome(d["outcome"]),
        executed_grasp=None if g is None else Grasp(_arr(g["pose"], arrays, "executed_grasp.pose"),
                                                    float(g["width"]), float(g["quality"])),
        n_views=int(d["n_views"]),
        stop_reason=StopReason(d["stop_reason"]),
        planning_time=float(d["planning_time"]),
        total_time=float(d["total_time"]),
        info=unpack_value(d["info"], arrays),
    )
