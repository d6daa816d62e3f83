"""The typed wire between the API and its clients (the viewer first of all).

One module says what goes over HTTP, so the API and the viewer cannot drift apart:

- :class:`JobState`: the states of a plan or comparison job (``queued`` -> ``running`` ->
  ``succeeded`` | ``failed`` | ``cancelled``); :data:`FINAL_STATES` are the last three.
- :class:`EventKind` and the payload models of ``GET /api/plans/{id}/events``:
  ``state`` (:class:`StateEvent`), ``progress`` (:class:`ProgressEvent`, the payload of
  :mod:`planner.plan` plus the landmark snapshot) and exactly one final ``end``
  (:class:`EndEvent`). :func:`parse_event` decodes one event and refuses any other kind.
- The landmark-snapshot codec. Per-landmark coverage (and the coverage planner's owners)
  is a *state*: only the latest value matters. The job store keeps one snapshot per job,
  overwritten in place, and the event stream attaches it to an outgoing ``progress`` (or
  ``end``) event whenever it changed since the last one sent on that connection. On the
  wire it is base64 text inside the event's JSON:

  - ``landmark_coverage_u8``: M bytes, byte k = floor(255 * min(Gamma_k / C*, 1)); decode
    as byte / 255. 255 means done (floor keeps a landmark that is not yet done below 255).
  - ``landmark_owner_i16``: M little-endian int16, the owning UAV of each landmark
    (coverage planner).

  The older form (``landmark_coverage`` / ``landmark_owner`` as JSON lists) is still read.
- :class:`LandmarkSet`: the landmark positions and normals of a plan or a preview
  (``GET /api/plans/{id}/landmarks``), float32 little-endian arrays in base64.
"""

from __future__ import annotations

import base64
from enum import Enum
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

__all__ = [
    "COVERAGE_KEY",
    "OWNER_KEY",
    "SNAPSHOT_KEYS",
    "encode_coverage",
    "decode_coverage",
    "encode_owner",
    "decode_owner",
    "JobState",
    "FINAL_STATES",
    "EventKind",
    "StateEvent",
    "AgentPose",
    "CloudAccess",
    "ProgressEvent",
    "EndEvent",
    "WireError",
    "parse_event",
    "LandmarkSet",
    "encode_f32",
    "decode_f32",
    "StructureGeometry",
    "encode_i32",
    "structure_warnings",
]

COVERAGE_KEY = "landmark_coverage_u8"
OWNER_KEY = "landmark_owner_i16"
SNAPSHOT_KEYS = (COVERAGE_KEY, OWNER_KEY)


class JobState(str, Enum):
    """State of a plan or comparison job."""

    queued = "queued"
    running = "running"
    succeeded = "succeeded"
    failed = "failed"
    cancelled = "cancelled"


FINAL_STATES = frozenset({JobState.succeeded.value, JobState.failed.value, JobState.cancelled.value})
"""States after which a job never changes (plain strings: they compare with store rows)."""


class EventKind(str, Enum):
    """The ``event:`` names of the plan event stream; nothing else is ever sent."""

    state = "state"
    progress = "progress"
    end = "end"


class WireError(ValueError):
    """An event the API does not send (unknown kind, malformed payload)."""


class StateEvent(BaseModel):
    """``state``: the job changed state (``cancel_requested`` while a cancel is pending)."""

    model_config = ConfigDict(extra="ignore")
    state: JobState
    cancel_requested: bool = False


class AgentPose(BaseModel):
    """One UAV in a progress event: position ``p`` (m, structure frame), camera axis ``n``."""

    model_config = ConfigDict(extra="allow")
    id: int
    mode: str | None = None
    p: list[float] = Field(min_length=3, max_length=3)
    n: list[float] = Field(min_length=3, max_length=3)


class CloudAccess(BaseModel):
    """A cloud access since the previous progress event."""

    model_config = ConfigDict(extra="allow")
    t: float
    agent: int
    reason: str | None = None


class ProgressEvent(BaseModel):
    """``progress``: the payload of :mod:`planner.plan` (t, coverage, errors, agents, cloud
    accesses; planners may add figures of their own, kept as extras) plus the landmark
    snapshot when it changed."""

    model_config = ConfigDict(extra="allow")
    t: float = 0.0
    coverage_fraction: float | None = None
    E_true: float | None = None
    E_cloud: float | None = None
    agents: list[AgentPose] = []
    cloud_accesses: list[CloudAccess] = []
    wall_time_s: float | None = None
    landmark_coverage_u8: str | None = None
    landmark_owner_i16: str | None = None


class EndEvent(BaseModel):
    """``end``: the job's final state, its error and summary; the stream closes after it."""

    model_config = ConfigDict(extra="ignore")
    state: JobState
    error: str | None = None
    summary: dict[str, Any] | None = None


_EVENT_MODELS: dict[str, type[BaseModel]] = {
    EventKind.state.value: StateEvent,
    EventKind.progress.value: ProgressEvent,
    EventKind.end.value: EndEvent,
}


def parse_event(kind: str, data: Any) -> StateEvent | ProgressEvent | EndEvent:
    """Decode the data of one event of kind ``kind``; :class:`WireError` for any kind the API
    does not send or a payload that does not fit it."""
    model = _EVENT_MODELS.get(kind)
    if model is None:
        raise WireError(f"unknown event kind {kind!r} (the API sends {', '.join(_EVENT_MODELS)})")
    if not isinstance(data, dict):
        raise WireError(f"{kind} event: expected a JSON object, got {type(data).__name__}")
    try:
        return model.model_validate(data)
    except ValueError as exc:
        raise WireError(f"{kind} event: {exc}") from None


# ----------------------------------------------------------------------------- codecs


def encode_coverage(fraction) -> str:
    """``fraction: (M,) float`` coverage as a fraction of C* (clipped to [0, 1]) -> base64 of M uint8."""
    f = np.nan_to_num(np.asarray(fraction, dtype=np.float64), nan=0.0)
    q = np.floor(np.clip(f, 0.0, 1.0) * 255.0).astype(np.uint8)
    return base64.b64encode(q.tobytes()).decode("ascii")


def decode_coverage(text: str) -> np.ndarray:
    """Inverse of :func:`encode_coverage`: ``(M,) float32`` in [0, 1] (1/255 steps)."""
    return np.frombuffer(base64.b64decode(text), dtype=np.uint8).astype(np.float32) / np.float32(255.0)


def encode_owner(owner) -> str:
    """``owner: (M,) int`` owning UAV per landmark -> base64 of M little-endian int16."""
    return base64.b64encode(np.asarray(owner, dtype="<i2").tobytes()).decode("ascii")


def decode_owner(text: str) -> np.ndarray:
    """Inverse of :func:`encode_owner`: ``(M,) int16``."""
    return np.frombuffer(base64.b64decode(text), dtype="<i2").astype(np.int16)


def encode_f32(array) -> str:
    """``(..., 3)`` array -> base64 of its float32 little-endian values (row-major)."""
    return base64.b64encode(np.ascontiguousarray(array, dtype="<f4").tobytes()).decode("ascii")


def decode_f32(text: str, columns: int = 3) -> np.ndarray:
    """Inverse of :func:`encode_f32`: ``(K, columns) float32``; :class:`WireError` when the
    byte count does not fit."""
    raw = base64.b64decode(text)
    if len(raw) % (4 * columns):
        raise WireError(f"expected a multiple of {4 * columns} bytes, got {len(raw)}")
    return np.frombuffer(raw, dtype="<f4").reshape(-1, columns).astype(np.float32)


class LandmarkSet(BaseModel):
    """Landmarks of a plan (``GET /api/plans/{id}/landmarks``) or of a scenario preview: the
    positions ``q_f32`` and outward normals ``m_f32`` (M x 3, m, structure frame) and the UAV
    start positions ``starts_f32`` (N x 3), each base64 of float32 little-endian."""

    count: int = Field(ge=0)
    q_f32: str
    m_f32: str
    starts_f32: str
    seed: int | None = None

    @classmethod
    def from_arrays(cls, q, m, starts, seed: int | None = None) -> "LandmarkSet":
        return cls(count=len(q), q_f32=encode_f32(q), m_f32=encode_f32(m), starts_f32=encode_f32(starts), seed=seed)

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(q, m, starts)`` as float32 arrays; :class:`WireError` when counts disagree."""
        q, m, starts = decode_f32(self.q_f32), decode_f32(self.m_f32), decode_f32(self.starts_f32)
        if len(q) != self.count or len(m) != self.count:
            raise WireError(f"landmark set: count {self.count} but {len(q)} positions and {len(m)} normals")
        return q, m, starts


class StructureGeometry(BaseModel):
    """A structure as the viewer draws it (``GET /api/structures/{id}/geometry``), after the
    requested scale / up axis / recentre: ``kind`` "mesh" (``vertices_f32`` V x 3 and
    ``faces_i32`` F x 3, base64 little-endian) or "points" (``points_f32``, subsampled to the
    server's cap); ``bounds`` [[x, y, z] min, [x, y, z] max] in m; ``warnings`` says what
    looks wrong (below the ground plane z = 0, implausible size) and what to change."""

    kind: str
    bounds: list[list[float]]
    vertices_f32: str | None = None
    faces_i32: str | None = None
    points_f32: str | None = None
    warnings: list[str] = []

    def arrays(self) -> tuple[np.ndarray | None, np.ndarray | None, np.ndarray | None]:
        """``(vertices, faces, points)`` (None where absent)."""
        verts = decode_f32(self.vertices_f32) if self.vertices_f32 else None
        faces = (
            np.frombuffer(base64.b64decode(self.faces_i32), dtype="<i4").reshape(-1, 3).astype(np.int32)
            if self.faces_i32
            else None
        )
        points = decode_f32(self.points_f32) if self.points_f32 else None
        return verts, faces, points


def encode_i32(array) -> str:
    """Integer array -> base64 of its int32 little-endian values (row-major)."""
    return base64.b64encode(np.ascontiguousarray(array, dtype="<i4").tobytes()).decode("ascii")


def structure_warnings(bounds) -> list[str]:
    """What looks wrong with a structure of ``bounds`` (2 x 3, m), each with what to change."""
    lo, hi = np.asarray(bounds, dtype=np.float64)
    size = float(np.max(hi - lo))
    out = []
    if lo[2] < -0.01 * max(size, 1.0):
        out.append(
            f"{-lo[2]:.3g} m of the structure is below the ground plane z = 0: set 'recentre' "
            "(puts its base on the ground) or fix the file's origin"
        )
    if size < 0.5:
        out.append(f"the structure is only {size:.3g} m across: a file in mm or cm needs scale 0.001 / 0.01")
    elif size > 2000:
        out.append(f"the structure is {size:.4g} m across: a file in mm needs scale 0.001")
    return out
