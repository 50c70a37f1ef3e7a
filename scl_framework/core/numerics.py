"""How a process computes: subnormal floats flushed to zero, the device, the precision.

Subnormal floats: weights that decay towards zero in training can become
subnormal; on x86 an operation with a subnormal operand or result takes a
microcode slow path, many times slower than the normal one (the measurements
are in docs/performance.md). Flushed to zero (FTZ) and read as zero (DAZ), a
subnormal changes no result a model could tell apart: it is below 1.2e-38.

The flag is a register of each thread (MXCSR on x86), not of the process, and
it governs every float operation of the thread, Python's and numpy's too. A new
thread copies it from the thread that starts it; torch's OpenMP intra-op
threads that exist already do not, so both functions below set it in them too
(one parallel region of the OpenMP runtime torch loaded). Hence two forms:

- :func:`subnormals_flushed`, a context manager (and decorator) that flushes in
  the calling thread for its duration and then restores what was there: what
  library code uses (``Trainer.adapt`` and ``Trainer.evaluate``, so also the
  live learner's adaptation thread; :func:`~scl_framework.learning.metrics.evaluate`;
  ``run_sequence``; the ``scl`` commands, which also run in-process in tests), so
  that running a model never changes the floats of the caller's own code;
- :func:`flush_subnormals`, for good: processes that only compute, the
  reproduction's worker processes (pool and Ray).

``--device`` and ``--precision`` are checked by :func:`check_device` and
:func:`check_precision` (one-line :class:`~scl_framework.core.errors.UserError`s);
:func:`autocast` is the context the trainer and the evaluation run forward
passes in: ``bf16`` is ``torch.autocast(device_type, dtype=torch.bfloat16)``,
``fp32`` changes nothing.
"""
from __future__ import annotations

import contextlib
import ctypes
import logging
import sys
from pathlib import Path
from typing import ContextManager, Iterator

import torch

from scl_framework.core.config import PRECISIONS
from scl_framework.core.errors import UserError

log = logging.getLogger(__name__)

DEVICE_TYPES = ("cpu", "cuda", "mps")
CPU_BF16_FLAGS = ("avx512_bf16", "amx_bf16")
"""/proc/cpuinfo flags of x86 CPUs that compute bf16 matrix products natively."""

_SUBNORMAL, _ONE = 5e-324, 1.0  # module globals, so that the product below is computed, never folded


def flushing() -> bool:
    """Whether this thread flushes subnormals now (its float unit reads one as zero)."""
    return _SUBNORMAL * _ONE == 0.0


def flush_subnormals() -> bool:
    """Flush subnormal floats to zero from now on, in this thread and its torch intra-op threads.

    Returns whether the CPU supports it (``torch.set_flush_denormal``: x86 with SSE3);
    where it does not, nothing changes and the result is False. Cheap to call again.
    """
    if not torch.set_flush_denormal(True):
        return False
    _set_openmp_team(True)
    return True


@contextlib.contextmanager
def subnormals_flushed() -> Iterator[bool]:
    """Flush subnormals in this thread (and its intra-op threads) inside the block, then put back
    what was there; yields whether they are flushed. Nests; also a decorator."""
    if flushing():
        yield True
        return
    if not torch.set_flush_denormal(True):
        yield False
        return
    _set_openmp_team(True)
    try:
        yield True
    finally:
        torch.set_flush_denormal(False)
        _set_openmp_team(False)


def _set_openmp_team(on: bool) -> None:
    """The flag in the OpenMP threads of this thread's team, which may have started before it."""
    if torch.get_num_threads() <= 1:
        return
    runtime = _openmp_runtime()
    if runtime is None:
        return
    try:
        body = ctypes.CFUNCTYPE(None, ctypes.c_void_p)(lambda _: torch.set_flush_denormal(on))
        parallel = runtime.GOMP_parallel
        parallel.argtypes = [type(body), ctypes.c_void_p, ctypes.c_uint, ctypes.c_uint]
        parallel.restype = None
        parallel(body, None, torch.get_num_threads(), 0)
    except (AttributeError, OSError) as exc:  # a runtime without the GNU entry point
        log.debug("could not set the subnormal flag in the OpenMP threads: %s", exc)


_RUNTIME: list[ctypes.CDLL | None] = []


def _openmp_runtime() -> ctypes.CDLL | None:
    """The OpenMP runtime torch loaded (Linux; None where it is not found). Looked up once."""
    if not _RUNTIME:
        _RUNTIME.append(_find_openmp_runtime())
    return _RUNTIME[0]


def _find_openmp_runtime() -> ctypes.CDLL | None:
    if not sys.platform.startswith("linux") or "OpenMP" not in torch.__config__.parallel_info():
        return None
    try:
        loaded = {line.split()[-1] for line in Path("/proc/self/maps").read_text().splitlines()
                  if ".so" in line}
    except OSError:
        return None
    candidates = sorted((p for p in loaded if Path(p).name.startswith(("libgomp", "libiomp", "libomp"))),
                        key=lambda p: str(Path(torch.__file__).parent) not in p)  # torch's own first
    for path in candidates:
        try:
            return ctypes.CDLL(path)
        except OSError:
            continue
    return None


# --- devices ----------------------------------------------------------------------------------

def check_device(name: str | None) -> torch.device:
    """The torch device ``name`` (None: cpu), or a one-line UserError if this machine has none such."""
    name = "cpu" if name in (None, "") else str(name)
    try:
        device = torch.device(name)
    except (RuntimeError, ValueError):
        raise UserError(f"unknown device '{name}'; expected cpu, cuda, cuda:N or mps") from None
    if device.type == "cpu":
        return device
    if device.type == "cuda":
        if not torch.cuda.is_available():
            why = "this torch was built without CUDA" if torch.version.cuda is None else "no CUDA device found"
            raise UserError(f"device '{name}' is not available: {why} (torch {torch.__version__}); use --device cpu")
        count = torch.cuda.device_count()
        if device.index is not None and device.index >= count:
            raise UserError(f"device '{name}' does not exist: this machine has {count} CUDA device(s), "
                            f"cuda:0 to cuda:{count - 1}")
        return device
    if device.type == "mps":
        if not torch.backends.mps.is_available():
            raise UserError(f"device '{name}' is not available: no Apple GPU (MPS) here; use --device cpu")
        return device
    raise UserError(f"device '{name}' cannot run a model here; expected cpu, cuda, cuda:N or mps")


# --- precision --------------------------------------------------------------------------------

def cpu_flags() -> set[str]:
    """The CPU's feature flags (Linux /proc/cpuinfo; empty where it cannot be read)."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return set()
    for line in text.splitlines():
        if line.startswith("flags"):
            return set(line.partition(":")[2].split())
    return set()


def bf16_supported(device: torch.device) -> tuple[bool, str]:
    """Whether ``device`` computes bf16 natively, and why not where it does not."""
    if device.type == "cpu":
        flags = cpu_flags()
        if any(flag in flags for flag in CPU_BF16_FLAGS):
            return True, ""
        return False, "this CPU has neither AVX-512-BF16 nor AMX (no avx512_bf16 / amx_bf16 in /proc/cpuinfo)"
    if device.type == "cuda":
        if torch.cuda.is_bf16_supported():
            return True, ""
        return False, f"{torch.cuda.get_device_name(device)} has no bf16 support"
    import warnings

    with warnings.catch_warnings(record=True) as caught:  # torch disables autocast with a warning
        warnings.simplefilter("always")
        torch.autocast(device.type, dtype=torch.bfloat16)
    if caught:
        return False, str(caught[0].message).splitlines()[0]
    return True, ""


def check_precision(precision: str | None, device: torch.device | str | None = None) -> str:
    """``precision`` (None: fp32) if ``device`` supports it, else a one-line UserError."""
    precision = precision or "fp32"
    if precision not in PRECISIONS:
        raise UserError(f"unknown precision '{precision}'; known: {', '.join(PRECISIONS)}")
    if precision == "bf16":
        device = device if isinstance(device, torch.device) else check_device(device)
        supported, why = bf16_supported(device)
        if not supported:
            raise UserError(f"--precision bf16 is not supported on {device}: {why}; use --precision fp32")
    return precision


def autocast(device: torch.device | str, precision: str) -> ContextManager:
    """The context forward passes run in: bf16 autocast, or nothing for fp32."""
    if precision == "fp32":
        return contextlib.nullcontext()
    device_type = device.type if isinstance(device, torch.device) else torch.device(device).type
    return torch.autocast(device_type, dtype=torch.bfloat16)


def prepare(device: str | None, precision: str | None) -> tuple[torch.device, str]:
    """``device`` and ``precision`` checked: what a command does before anything computes."""
    checked = check_device(device)
    return checked, check_precision(precision, checked)
