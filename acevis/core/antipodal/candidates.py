"""What flows between the detector's stages: the candidates that are still in, what each stage
measured on them, and how many passed each stage."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import torch


@dataclass
class Candidates:
    """Grasp candidates as they pass the stages; row n of every tensor is candidate n (N rows).

    Set from the start: ``centres`` (N, 3) world, ``rot`` (N, 3, 3) world (grasp axes x, y, z as
    columns), ``src`` (N,) long approach source (0 top-down, 1 tilted, 2 along the view, -1 a given
    pose), ``index`` (N,) long (the row among the sampled or given candidates).

    Set by :func:`~acevis.core.antipodal.stages.closing_line` (centres then re-centred between the
    contacts): ``half_w`` (N,) half the central contact distance (m), ``shift`` (N,) the re-centring
    along grasp y (m), ``observed`` (N,) the smaller share of observed voxels at the two contacts.

    Set by :func:`~acevis.core.antipodal.stages.collision`: ``cg`` (N, 3) grid coordinates of the
    centres, ``axes_g`` (N, 3, 3) grid displacement per metre along the grasp axes x, y, z,
    ``clearance`` (N,) metres from the opened gripper to the nearest obstacle,
    ``unobserved_fingers`` / ``unobserved_palm`` (N,) the unobserved share of their points.
    """

    centres: torch.Tensor
    rot: torch.Tensor
    src: torch.Tensor
    index: torch.Tensor
    half_w: torch.Tensor | None = None
    shift: torch.Tensor | None = None
    observed: torch.Tensor | None = None
    cg: torch.Tensor | None = None
    axes_g: torch.Tensor | None = None
    clearance: torch.Tensor | None = None
    unobserved_fingers: torch.Tensor | None = None
    unobserved_palm: torch.Tensor | None = None

    def __len__(self) -> int:
        return len(self.centres)

    def select(self, keep: torch.Tensor) -> Candidates:
        """The candidates at rows ``keep`` (long indices or a bool mask (N,)), every field alike."""
        rows: dict[str, Any] = {f.name: (None if (v := getattr(self, f.name)) is None else v[keep])
                                for f in dataclasses.fields(self)}
        return Candidates(**rows)

    def need(self, name: str) -> torch.Tensor:
        """Field ``name``, which an earlier stage must have set."""
        v = getattr(self, name)
        if v is None:
            raise ValueError(f"Candidates.{name} is not set: run the stage that measures it first")
        return v


@dataclass
class Sweep:
    """What :func:`~acevis.core.antipodal.stages.closing_sweep` measured per candidate (N,): ``ok``
    bool (nothing in the sweep beyond the contacts, both pads touch, tilt within the friction cone),
    ``patch`` the share of the pad lines near the centre touching the object, ``theta`` radians (the
    worse of the contact normals' and the faces' tilt from the closing axis), ``unobserved_sweep``
    the unobserved share of the closing path."""

    ok: torch.Tensor
    patch: torch.Tensor
    theta: torch.Tensor
    unobserved_sweep: torch.Tensor


@dataclass
class Scores:
    """What :func:`~acevis.core.antipodal.stages.score` gives per candidate (N,): ``ok`` bool (passed
    every test), ``quality`` in [0, 1], the measures ``antipodality``, ``observed`` (observed-ness
    factor), ``unobserved`` (share of fingers and closing path), and the opening ``width`` (m)."""

    ok: torch.Tensor
    quality: torch.Tensor
    antipodality: torch.Tensor
    observed: torch.Tensor
    unobserved: torch.Tensor
    width: torch.Tensor


@dataclass(frozen=True)
class StageCounts:
    """How many candidates each stage kept (why no grasp passed): ``candidates`` sampled or given,
    ``closing_line`` with a centre inside the object and contacts on both sides (in the bbox),
    ``observed_contacts`` of those with both contacts on observed surface, ``collision_free`` of those
    whose opened gripper clears every obstacle, ``passed`` of those that passed the closing sweep and
    scored above 0 (before ``max_grasps`` is applied)."""

    candidates: int
    closing_line: int
    observed_contacts: int
    collision_free: int
    passed: int
