"""Optional compiled kernels.

The coverage controller's inner loops (per-owner footprint sums, controls, flow step,
distance bounds, landmark barrier terms, Voronoi gradient test) are bound by numpy's
per-call overhead at the thesis sizes: a numpy step is ~50 calls on arrays of a few
hundred elements (70-125 us), against 26-48 us for the compiled step. Their scalar
versions, compiled with numba, do the same arithmetic in one call each. numba is
optional: without it, or with the environment variable ``PLANNER_JIT=0``, every caller
uses its numpy implementation, which stays the reference the compiled kernels are
tested against (``tests/planner/test_jit.py``, ``tests/planner/planners/test_coverage.py``).
The inspection planner's separation filter (a cyclic projection over the neighbours of
every agent, :mod:`planner.planners.inspection.kernels`) is one such kernel too: 3 us
against 180 us for its numpy version at 4 agents (the thesis scenario), same trajectories
to 1e-9 m (``tests/planner/planners/test_inspection_reference.py``).

The inspection planner's pair, line-search, axis and view kernels are too
(:mod:`planner.planners.inspection.kernels`). A kernel may call another one (a module
global that is ``compiled``): numba compiles the callee in, and the interpreted function
calls the callee's wrapper, so the numpy reference of a kernel stays its own Python.

``kernel = compiled(function)`` wraps a numba-compatible scalar ``function``; the first
call imports numba (~0.3 s) and compiles it, cached on disk next to the module
(``__pycache__``), so later processes only load it. ``kernel.enabled`` tells whether
calling it is worth it, and ``kernel.get()`` returns the compiled dispatcher itself for
hot loops.
"""

from __future__ import annotations

import functools
import importlib.util
import os
import types
import warnings
from typing import Callable

__all__ = ["compiled", "jit_enabled", "numba_installed"]


def jit_enabled() -> bool:
    """numba is installed and ``PLANNER_JIT`` is not ``0``."""
    if os.environ.get("PLANNER_JIT", "1").strip().lower() in ("0", "false", "no", "off"):
        return False
    return _numba_installed()


def numba_installed() -> bool:
    """numba imports, whatever ``PLANNER_JIT`` says (a choice that must not depend on the
    switch, e.g. a backend whose numpy and compiled paths give the same numbers)."""
    return _numba_installed()


@functools.cache
def _numba_installed() -> bool:
    """numba imports (a broken install, e.g. built for another numpy, falls back to numpy
    with a warning instead of failing the plan)."""
    if importlib.util.find_spec("numba") is None:
        return False
    try:
        import numba  # noqa: F401
    except Exception as exc:  # noqa: BLE001 -- any import failure
        warnings.warn(
            f"numba is installed but does not import ({exc}); using the numpy kernels", RuntimeWarning, stacklevel=2
        )
        return False
    return True


class compiled:  # noqa: N801 (used as a decorator)
    """A scalar kernel compiled by numba on first call (see the module docstring)."""

    def __init__(self, function: Callable):
        self.function = function
        self.__doc__ = function.__doc__
        self.__name__ = function.__name__
        self._compiled: Callable | None = None

    @property
    def enabled(self) -> bool:
        """:func:`jit_enabled` (read when a caller is built, so the switch applies per run)."""
        return jit_enabled()

    def get(self) -> Callable:
        """The numba dispatcher (imports numba the first time; compiles at its first call).
        Hot loops keep it and call it directly, without this wrapper's overhead."""
        if self._compiled is None:
            import numba

            # Strict IEEE arithmetic (no fastmath): the same numbers as the numpy path up to
            # summation order.
            self._compiled = numba.njit(cache=True, nogil=True)(self._with_compiled_callees())
        return self._compiled

    def _with_compiled_callees(self) -> Callable:
        """``function`` with the other kernels it calls (module globals that are
        :class:`compiled`) bound to their dispatchers, so numba can inline them; calling
        ``function`` itself (interpreted) goes through their wrappers as before."""
        fn = self.function
        callees = {
            name: value.get()
            for name, value in fn.__globals__.items()
            if isinstance(value, compiled) and value is not self and name in fn.__code__.co_names
        }
        if not callees:
            return fn
        bound = types.FunctionType(fn.__code__, {**fn.__globals__, **callees}, fn.__name__, fn.__defaults__)
        bound.__qualname__, bound.__module__ = fn.__qualname__, fn.__module__
        return bound

    def __call__(self, *args):
        return self.get()(*args)
