"""A small bounded memo for the fleet's re-timing: de-confliction tries one wait on one UAV at a
time and re-times and re-checks the whole fleet after each, so most of the fleet's sorties are
timed and sampled again unchanged; keyed by the bytes of the arrays that decide the result."""

from __future__ import annotations

from collections import OrderedDict
from typing import Any, Callable

import numpy as np


class BoundedMemo:
    """``get(key, compute)``: the remembered value of ``key`` or ``compute()`` (remembered);
    the least recently used of more than ``size`` entries are forgotten."""

    def __init__(self, size: int):
        self.size = size
        self._store: OrderedDict[Any, Any] = OrderedDict()

    def get(self, key: Any, compute: Callable[[], Any]) -> Any:
        if key in self._store:
            self._store.move_to_end(key)
            return self._store[key]
        value = compute()
        self._store[key] = value
        while len(self._store) > self.size:
            self._store.popitem(last=False)
        return value


def array_key(*arrays: np.ndarray | None) -> tuple:
    """A hashable key of ``arrays`` (dtype, shape and bytes; None kept as None)."""
    return tuple(None if a is None else (a.dtype.str, a.shape, np.ascontiguousarray(a).tobytes()) for a in arrays)
