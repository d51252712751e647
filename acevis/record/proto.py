"""The project's own protobuf messages, for what no Foxglove schema carries.

Built at import time from a descriptor (no ``protoc`` step) in a private descriptor pool; the
MCAP schema record holds the serialised ``FileDescriptorSet``, so any protobuf-aware reader
(``mcap_protobuf``, Foxglove, Rerun's MCAP loader) decodes these channels. Equivalent ``.proto``::

    package acevis;
    message NdArray { string name = 1; string dtype = 2; repeated uint32 shape = 3; bytes data = 4; }
    message Record  { string kind = 1; string json = 2; repeated NdArray arrays = 3; }
    message Timing  { string stage = 1; double seconds = 2; }
    message StepSummary {
      uint32 step = 1; double sim_time = 2; double best_quality = 3; int32 best_grasp = 4;
      int32 chosen = 5; string stop_reason = 6; repeated double scores = 7;
      repeated bool reachable = 8; repeated Timing timings = 9; uint32 n_grasps = 10;
      uint32 n_candidates = 11; double chosen_score = 12;
    }

``Record`` is the exact form of a data-model message (``json`` from :mod:`acevis.record.serialize`,
``dtype`` a numpy dtype string such as ``<f4``, ``data`` the C-order bytes). ``StepSummary`` is
for plots (-1 stands for "none" in ``best_grasp``/``chosen``).
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from numpy.typing import NDArray

PACKAGE = "acevis"
FILE_NAME = "acevis/record.proto"

_F = descriptor_pb2.FieldDescriptorProto
_OPT, _REP = _F.LABEL_OPTIONAL, _F.LABEL_REPEATED


def _file() -> descriptor_pb2.FileDescriptorProto:
    fdp = descriptor_pb2.FileDescriptorProto(name=FILE_NAME, package=PACKAGE, syntax="proto3")

    def msg(name: str, fields: list[tuple[str, int, Any, Any, str]]) -> None:
        m = fdp.message_type.add(name=name)
        for fname, num, typ, label, type_name in fields:
            f = m.field.add(name=fname, number=num, type=typ, label=label)
            if type_name:
                f.type_name = type_name

    msg("NdArray", [("name", 1, _F.TYPE_STRING, _OPT, ""), ("dtype", 2, _F.TYPE_STRING, _OPT, ""),
                    ("shape", 3, _F.TYPE_UINT32, _REP, ""), ("data", 4, _F.TYPE_BYTES, _OPT, "")])
    msg("Record", [("kind", 1, _F.TYPE_STRING, _OPT, ""), ("json", 2, _F.TYPE_STRING, _OPT, ""),
                   ("arrays", 3, _F.TYPE_MESSAGE, _REP, ".acevis.NdArray")])
    msg("Timing", [("stage", 1, _F.TYPE_STRING, _OPT, ""), ("seconds", 2, _F.TYPE_DOUBLE, _OPT, "")])
    msg("StepSummary", [
        ("step", 1, _F.TYPE_UINT32, _OPT, ""), ("sim_time", 2, _F.TYPE_DOUBLE, _OPT, ""),
        ("best_quality", 3, _F.TYPE_DOUBLE, _OPT, ""), ("best_grasp", 4, _F.TYPE_INT32, _OPT, ""),
        ("chosen", 5, _F.TYPE_INT32, _OPT, ""), ("stop_reason", 6, _F.TYPE_STRING, _OPT, ""),
        ("scores", 7, _F.TYPE_DOUBLE, _REP, ""), ("reachable", 8, _F.TYPE_BOOL, _REP, ""),
        ("timings", 9, _F.TYPE_MESSAGE, _REP, ".acevis.Timing"), ("n_grasps", 10, _F.TYPE_UINT32, _OPT, ""),
        ("n_candidates", 11, _F.TYPE_UINT32, _OPT, ""), ("chosen_score", 12, _F.TYPE_DOUBLE, _OPT, ""),
    ])
    return fdp


@functools.cache
def _pool() -> descriptor_pool.DescriptorPool:
    pool = descriptor_pool.DescriptorPool()
    pool.Add(_file())
    return pool


@functools.cache
def message_class(name: str) -> Any:
    """The generated class of ``acevis.<name>`` (``Record``, ``NdArray``, ``StepSummary``, ``Timing``)."""
    return message_factory.GetMessageClass(_pool().FindMessageTypeByName(f"{PACKAGE}.{name}"))


@functools.cache
def schema_data() -> bytes:
    """The serialised ``FileDescriptorSet`` an MCAP schema record of encoding "protobuf" holds."""
    fds = descriptor_pb2.FileDescriptorSet()
    fds.file.append(_file())
    return fds.SerializeToString()


def encode_record(kind: str, doc_json: str, arrays: list[NDArray[Any]]) -> bytes:
    """Serialise one ``acevis.Record``."""
    rec = message_class("Record")(kind=kind, json=doc_json)
    for i, a in enumerate(arrays):
        a = np.ascontiguousarray(a)
        rec.arrays.add(name=str(i), dtype=a.dtype.str, shape=list(a.shape), data=a.tobytes())
    return rec.SerializeToString()


def decode_arrays(rec: Any) -> list[NDArray[Any]]:
    """The numpy arrays of a decoded ``acevis.Record`` (writable copies, dtype and shape as logged)."""
    out = []
    for a in rec.arrays:
        dt = np.dtype(a.dtype)
        out.append(np.frombuffer(a.data, dtype=dt).reshape(tuple(a.shape)).copy())
    return out
