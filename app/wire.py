"""Compact per-landmark state carried by the progress event stream.

Per-landmark coverage (and the coverage planner's owners) is a *state*: only the latest
value matters. The job store keeps one snapshot per job, overwritten in place, and the
event stream (``GET /plans/{id}/events``) attaches it to an outgoing ``progress`` (or
``end``) event whenever it changed since the last one sent on that connection. On the
wire it is base64 text inside the event's JSON:

- ``landmark_coverage_u8``: M bytes, byte k = floor(255 * min(Gamma_k / C*, 1)); decode as
  byte / 255. 255 means done (floor keeps a landmark that is not yet done below 255).
- ``landmark_owner_i16``: M little-endian int16, the owning UAV of each landmark
  (coverage planner).

The older form (``landmark_coverage`` / ``landmark_owner`` as JSON lists) is still read.
"""

from __future__ import annotations

import base64

import numpy as np

__all__ = ["COVERAGE_KEY", "OWNER_KEY", "SNAPSHOT_KEYS", "encode_coverage", "decode_coverage", "encode_owner",
           "decode_owner"]

COVERAGE_KEY = "landmark_coverage_u8"
OWNER_KEY = "landmark_owner_i16"
SNAPSHOT_KEYS = (COVERAGE_KEY, OWNER_KEY)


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
