"""What every sandboxed child of the API shares -- structure parsers (:mod:`app.parse_worker`) and
planning workers (:mod:`app.jobs.pool`): its environment, dying with its parent, and the
resource limits it runs under.

Limits are set from inside the child after it has imported its libraries, so the memory
budget measures the work (parsing, planning), not loading shared libraries: ``RLIMIT_AS`` =
what the process already maps + the budget, ``RLIMIT_CPU`` = CPU used so far + the budget.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import resource
import signal
from pathlib import Path

from app.settings import Settings

__all__ = [
    "child_environment",
    "die_with_parent",
    "vm_bytes",
    "limit_self",
    "job_limits",
    "JobLimitState",
    "CPULimitExceeded",
]

ROOT = Path(__file__).resolve().parents[1]


def child_environment(**extra: str) -> dict[str, str]:
    """The environment of a sandboxed child: this one, one BLAS/OpenMP thread per process
    (one job, one core), the project on ``PYTHONPATH`` (a checkout that is not installed
    still runs its own code), plus ``extra``."""
    env = dict(os.environ)
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        env.setdefault(var, "1")
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    env.update(extra)
    return env


def die_with_parent() -> None:
    """Ask Linux to SIGKILL this process when its parent (the API server) dies."""
    try:
        import ctypes

        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


CHILD_NICENESS = 10
"""How much lower the CPU priority of plan workers and export/parse children is than the API's:
on a small machine the planning never starves ``/api/health`` and the event streams."""


def yield_cpu_to_the_api() -> None:
    """Lower this process' CPU priority by :data:`CHILD_NICENESS` (best effort)."""
    try:
        os.nice(CHILD_NICENESS)
    except OSError:
        pass


def vm_bytes() -> int:
    """Current virtual memory size of this process."""
    with open("/proc/self/status", encoding="ascii") as fh:
        for line in fh:
            if line.startswith("VmSize:"):
                return int(line.split()[1]) * 1024
    return 0


def limit_self(memory_mb: int, cpu_s: int, *, file_mb: int = 64) -> None:
    """Hard limits for a one-shot child: ``cpu_s`` more CPU seconds, ``memory_mb`` more address
    space, no core dumps, files of at most ``file_mb``."""
    used_cpu = resource.getrusage(resource.RUSAGE_SELF)
    cpu_now = int(used_cpu.ru_utime + used_cpu.ru_stime) + 1
    resource.setrlimit(resource.RLIMIT_CPU, (cpu_now + cpu_s, cpu_now + cpu_s + 5))
    mem = vm_bytes() + memory_mb * 1024 * 1024
    resource.setrlimit(resource.RLIMIT_AS, (mem, mem))
    resource.setrlimit(resource.RLIMIT_CORE, (0, 0))
    resource.setrlimit(resource.RLIMIT_FSIZE, (file_mb * 1024 * 1024, file_mb * 1024 * 1024))


class CPULimitExceeded(Exception):
    """A job used up its CPU-time budget (SIGXCPU)."""


@dataclasses.dataclass
class JobLimitState:
    """What :func:`job_limits` saw: ``cpu_exceeded`` once SIGXCPU arrived. The exception the
    handler raises can surface as another one (numpy turns an exception raised while it
    converts an argument into ``TypeError: 'axis' must be ...``), so the runner asks this."""

    cpu_exceeded: bool = False


@contextlib.contextmanager
def job_limits(settings: Settings, state: JobLimitState | None = None):
    """CPU-time (RLIMIT_CPU soft limit, SIGXCPU -> :class:`CPULimitExceeded`) and memory
    (RLIMIT_AS soft limit: what the worker already maps + ``job_memory_mb``) for one job.

    Only soft limits are lowered, so they are raised again for the next job."""
    old_cpu = resource.getrlimit(resource.RLIMIT_CPU)
    old_as = resource.getrlimit(resource.RLIMIT_AS)
    old_handler = None
    state = state if state is not None else JobLimitState()
    if settings.job_cpu_s:
        used = resource.getrusage(resource.RUSAGE_SELF)
        soft = int(used.ru_utime + used.ru_stime) + 1 + settings.job_cpu_s
        if old_cpu[1] != resource.RLIM_INFINITY:
            soft = min(soft, old_cpu[1])

        def on_xcpu(signum, frame):
            resource.setrlimit(resource.RLIMIT_CPU, old_cpu)  # room to unwind and report
            state.cpu_exceeded = True
            raise CPULimitExceeded()

        old_handler = signal.signal(signal.SIGXCPU, on_xcpu)
        resource.setrlimit(resource.RLIMIT_CPU, (soft, old_cpu[1]))
    if settings.job_memory_mb:
        soft = vm_bytes() + settings.job_memory_mb * 1024 * 1024
        if old_as[1] != resource.RLIM_INFINITY:
            soft = min(soft, old_as[1])
        resource.setrlimit(resource.RLIMIT_AS, (soft, old_as[1]))
    try:
        yield state
    finally:
        resource.setrlimit(resource.RLIMIT_AS, old_as)
        resource.setrlimit(resource.RLIMIT_CPU, old_cpu)
        if old_handler is not None:
            signal.signal(signal.SIGXCPU, old_handler)
