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

The inspection planner's pair, line-search, axis, view, coverage and watch kernels are too
(:mod:`planner.planners.inspection.kernels`), its whole motion step
(:mod:`planner.planners.inspection.move_kernel`), and its whole ordinary step, those kernels
called in one (:mod:`planner.planners.inspection.fused_step`). A kernel may call another one (a module
global that is ``compiled``): numba compiles the callee in, and the interpreted function
calls the callee's wrapper, so the numpy reference of a kernel stays its own Python.

``kernel = compiled(function)`` wraps a numba-compatible scalar ``function``; the first
call imports numba (~0.3 s) and compiles it, cached on disk next to the module
(``__pycache__``), so later processes only load it. ``kernel.enabled`` tells whether
calling it is worth it, and ``kernel.get()`` returns the compiled dispatcher itself for
hot loops.

Ahead of time: ``make setup`` runs :mod:`scripts.build_kernels`, which runs representative
plans and exports, records every signature the kernels were called with and compiles them
into one extension module (``planner/_aot_kernels*.so``, numba's ``pycc``) with a manifest
(``planner/_aot_kernels.json``) naming the exports and a digest of the kernel modules'
sources. A process then loads the kernels with that module (under a millisecond) instead of
importing numba and its compiler (~1 s of CPU per process: the whole cost of a one-shot
``plan`` of the thesis scenarios). A call whose argument types match none of a kernel's
exported signatures (an array of another dtype or layout, a read-only array) goes to the
numba dispatcher as before, so results never depend on which one ran (the same compiler and
IR; ``tests/planner/test_jit.py`` checks both on the same inputs). A manifest whose digest
differs from the sources (a kernel edited since the build) is ignored, as numba ignores a
stale cache; ``PLANNER_AOT=0`` ignores the module too.
"""

from __future__ import annotations

import functools
import hashlib
import importlib
import importlib.util
import json
import os
import types
import warnings
from pathlib import Path
from typing import Any, Callable

import numpy as np

__all__ = ["compiled", "jit_enabled", "kernels_available", "aot_kernels", "sources_digest", "kernel_operands"]

AOT_MODULE = "planner._aot_kernels"
"""The ahead-of-time compiled kernels' extension module (built by ``scripts/build_kernels.py``)."""
AOT_MANIFEST = Path(__file__).with_name("_aot_kernels.json")
"""Its manifest: ``{"sources": digest, "files": [...], "kernels": {key: [[export, spec], ...]}}``."""
PACKAGE_ROOT = Path(__file__).resolve().parents[1]


def kernel_operands(*arrays: Any) -> list[np.ndarray]:
    """``arrays`` as float64 arrays of their one broadcast shape, each writeable and
    C-contiguous as the ahead-of-time signatures take them. Unlike ``np.broadcast_arrays``
    (stride-0 views whose writeable flag numpy deprecates, and that no exported signature
    matches), an array that has to grow is copied; one already of the shape is passed as is."""
    out = [np.asarray(x, dtype=np.float64) for x in arrays]
    shape = np.broadcast_shapes(*(x.shape for x in out))
    return [
        x if x.shape == shape and x.flags.c_contiguous and x.flags.writeable else np.array(np.broadcast_to(x, shape))
        for x in out
    ]


def _switch_off(name: str) -> bool:
    return os.environ.get(name, "1").strip().lower() in ("0", "false", "no", "off")


def jit_enabled() -> bool:
    """Compiled kernels are available (:func:`kernels_available`) and ``PLANNER_JIT`` is not
    ``0``."""
    if _switch_off("PLANNER_JIT"):
        return False
    return kernels_available()


def kernels_available() -> bool:
    """The ahead-of-time kernels load or numba imports, whatever ``PLANNER_JIT`` says (a
    choice that must not depend on the switch, e.g. a backend whose numpy and compiled paths
    give the same numbers)."""
    return aot_kernels() is not None or _numba_installed()


def sources_digest(files: list[str]) -> str:
    """sha256 over the kernel modules' sources, ``files`` relative to the repository root."""
    h = hashlib.sha256()
    for name in files:
        h.update(name.encode())
        h.update((PACKAGE_ROOT / name).read_bytes())
    return h.hexdigest()


def aot_kernels() -> tuple[Any, dict] | None:
    """``(module, {kernel key: [(export name, argument specs), ...]})`` of the ahead-of-time
    kernels when they are built for these sources and ``PLANNER_AOT`` is not ``0``, else None."""
    if _switch_off("PLANNER_AOT"):
        return None
    return _load_aot()


@functools.cache
def _load_aot() -> tuple[Any, dict] | None:
    try:
        manifest = json.loads(AOT_MANIFEST.read_text())
        if manifest["sources"] != sources_digest(manifest["files"]):
            return None
        module = importlib.import_module(AOT_MODULE)
    except (OSError, ValueError, KeyError, ImportError):
        return None
    return module, manifest["kernels"]


def _checker(spec: list) -> Callable[[Any], bool]:
    """A test that a value has the numba type ``spec`` describes (``scripts/build_kernels.py``
    writes them): arrays by dtype, dimensions, layout and writability, scalars by kind."""
    kind = spec[0]
    if kind == "array":
        _, dtype_name, ndim, layout, readonly = spec
        dtype, writeable = np.dtype(dtype_name), not readonly
        contiguous = {"C": "c_contiguous", "F": "f_contiguous"}.get(layout)

        def array(value: Any) -> bool:
            if type(value) is not np.ndarray or value.ndim != ndim or value.dtype != dtype:
                return False
            flags = value.flags
            return flags.writeable == writeable and (contiguous is None or getattr(flags, contiguous))

        return array
    if kind == "float":
        return lambda value: isinstance(value, float)
    if kind == "int":
        return lambda value: isinstance(value, (int, np.int64)) and not isinstance(value, bool)
    if kind == "bool":
        return lambda value: isinstance(value, (bool, np.bool_))
    if kind == "tuple":
        items = [_checker(item) for item in spec[1]]
        return lambda value: (
            isinstance(value, tuple) and len(value) == len(items) and all(c(v) for c, v in zip(items, value))
        )
    return lambda value: False


def _test_expression(spec: list, name: str, constants: dict[str, Any]) -> str:
    """The Python expression of :func:`_checker`'s test of ``spec`` on the variable ``name``
    (constants it needs are added to ``constants``)."""
    kind = spec[0]
    if kind == "array":
        _, dtype_name, ndim, layout, readonly = spec
        dtype = f"_dtype{len(constants)}"
        constants[dtype] = np.dtype(dtype_name)
        flags = f"_flags{len(constants)}"  # read once: each .flags builds an object
        test = (
            f"type({name}) is _ndarray and {name}.ndim == {ndim} "
            f"and ({name}.dtype is {dtype} or {name}.dtype == {dtype}) "
            f"and ({flags} := {name}.flags).writeable is {not readonly}"
        )
        contiguous = {"C": "c_contiguous", "F": "f_contiguous"}.get(layout)
        return f"({test} and {flags}.{contiguous})" if contiguous else f"({test})"
    if kind == "float":
        return f"isinstance({name}, float)"
    if kind == "int":
        return f"(isinstance({name}, (int, _int64)) and not isinstance({name}, bool))"
    if kind == "bool":
        return f"isinstance({name}, (bool, _bool))"
    if kind == "tuple":
        items = [_test_expression(item, f"{name}[{k}]", constants) for k, item in enumerate(spec[1])]
        return f"(isinstance({name}, tuple) and len({name}) == {len(items)}" + "".join(f" and {t}" for t in items) + ")"
    return "False"


def _signature_test(specs: list) -> Callable[..., bool]:
    """One function testing a whole argument list against ``specs`` (what :func:`_checker`
    tests per argument), generated as a single expression: measured on move_kernel's 16
    arguments (a tuple of 12 arrays among them), 5.3 us a call against 11 us for a loop of
    the per-argument checks; the inspection planner makes eight such calls a step. Arrays
    and tuples that are the objects of the last match skip their test (``seen``)."""
    constants: dict[str, Any] = {"_ndarray": np.ndarray, "_int64": np.int64, "_bool": np.bool_}
    names = [f"a{k}" for k in range(len(specs))]
    tests = []
    for k, (spec, name) in enumerate(zip(specs, names)):
        test = _test_expression(spec, name, constants)
        # An array or tuple that passed last time passes again (its type, dimensions and
        # layout cannot change; its writability could, by an explicit flags assignment,
        # which no kernel caller makes): most arguments are the same objects every step.
        tests.append(f"({name} is _seen[{k}] or {test})" if spec[0] in ("array", "tuple") else test)
    body = " and ".join(tests) or "True"
    source = f"def test({', '.join(names)}):\n    return {body}\n"
    seen: list[Any] = [None] * len(specs)
    namespace = {**constants, "_seen": seen}
    exec(compile(source, "<planner._jit signature test>", "exec"), namespace)  # noqa: S102 -- our own specs
    test_function = namespace["test"]
    test_function.seen = seen  # set by the caller after a match (see _AheadOfTime.__call__)
    return test_function


class _AheadOfTime:
    """Calls a kernel's exported function whose signature the arguments match, else the
    numba dispatcher (built on first need)."""

    def __init__(self, kernel: compiled, exports: list[tuple[Callable, list]]):
        self._kernel = kernel
        self._exports = [(function, len(specs), _signature_test(specs)) for function, specs in exports]

    def __call__(self, *args):
        for function, count, test in self._exports:
            if count == len(args) and test(*args):
                test.seen[:] = args  # the objects that passed (held until the next call)
                return function(*args)
        return self._kernel.dispatcher()(*args)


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

    registry: list[compiled] = []
    """Every kernel defined (read by ``scripts/build_kernels.py``)."""

    def __init__(self, function: Callable):
        self.function = function
        self.__doc__ = function.__doc__
        self.__name__ = function.__name__
        self.key = f"{function.__module__}.{function.__qualname__}"
        """The kernel's name in the ahead-of-time manifest."""
        self._compiled: Callable | None = None
        self._dispatcher: Callable | None = None
        compiled.registry.append(self)

    @property
    def enabled(self) -> bool:
        """:func:`jit_enabled` (read when a caller is built, so the switch applies per run)."""
        return jit_enabled()

    def get(self) -> Callable:
        """The compiled kernel: its ahead-of-time exports when built, else the numba
        dispatcher (imports numba the first time; compiles at its first call). Hot loops
        keep it and call it directly, without this wrapper's overhead."""
        if self._compiled is None:
            aot = aot_kernels()
            if aot is not None:
                # A kernel the build never saw called has no exports: numba only if it is called.
                module, kernels = aot
                exports = [(getattr(module, name), specs) for name, specs in kernels.get(self.key, ())]
                self._compiled = _AheadOfTime(self, exports)
            else:
                self._compiled = self.dispatcher()
        return self._compiled

    def dispatcher(self) -> Callable:
        """The numba dispatcher itself (imports numba the first time)."""
        if self._dispatcher is None:
            import numba

            # Strict IEEE arithmetic (no fastmath): the same numbers as the numpy path up to
            # summation order.
            self._dispatcher = numba.njit(cache=True, nogil=True)(self._with_compiled_callees())
        return self._dispatcher

    def _with_compiled_callees(self) -> Callable:
        """``function`` with the other kernels it calls (module globals that are
        :class:`compiled`) bound to their dispatchers, so numba can inline them; calling
        ``function`` itself (interpreted) goes through their wrappers as before."""
        fn = self.function
        callees = {
            name: value.dispatcher()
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
