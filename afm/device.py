"""Warp start-up and device choice."""

from __future__ import annotations

import functools
import logging
import os
import threading

import numpy as np
import warp as wp

__all__ = ["init", "resolve_device", "available_devices", "pair_buffers", "free_memory", "THREADS_ENV", "cpu_threads",
           "run_parts"]

THREADS_ENV = "AFM_CPU_THREADS"  # concurrent CPU launches per evaluation or batch of paths (default: the cores)


def cpu_threads() -> int:
    """Concurrent CPU launches that an evaluation or a batch of paths splits into: the
    environment's AFM_CPU_THREADS (an integer >= 1), else one per core. A study's local Dask
    workers get their share of the cores this way."""
    value = os.environ.get(THREADS_ENV, "").strip()
    if not value:
        return os.cpu_count() or 1
    try:
        n = int(value)
    except ValueError:
        n = 0
    if n < 1:
        raise ValueError(f"{THREADS_ENV}={value!r}; expected an integer >= 1 (concurrent CPU launches)")
    return n


def run_parts(n: int, threads: int, run) -> None:
    """run(s, e, t) for the parts [s, e) of range(n) cut into ``threads`` (t: the part's
    index), each in a thread of its own (Warp runs one CPU launch on one thread; launches
    from several threads overlap); an exception of any part is raised again here, after
    every part has ended."""
    if threads <= 1:
        run(0, n, 0)
        return
    cuts = np.linspace(0, n, threads + 1).astype(int)
    failed = []

    def guarded(s: int, e: int, t: int) -> None:
        try:
            run(s, e, t)
        except BaseException as exc:  # raised again below, in the caller's thread
            failed.append(exc)

    pool = [threading.Thread(target=guarded, args=(int(a), int(b), j)) for j, (a, b) in enumerate(zip(cuts[:-1], cuts[1:]))]
    for t in pool:
        t.start()
    for t in pool:
        t.join()
    if failed:
        raise failed[0]


@functools.cache
def init() -> None:
    """Initialise Warp once, quietly (Warp's start-up and module-load messages off)."""
    wp.config.log_level = logging.WARNING
    wp.init()


def available_devices() -> list[str]:
    """Names of the devices afm can run on: ``"cpu"`` and, when present, ``"cuda:N"``."""
    init()
    return [str(d) for d in wp.get_devices()]


def resolve_device(device: str | None = None) -> str:
    """Return a Warp device name for ``device`` (``None`` means ``"cpu"``).

    Raises ValueError naming the device and the ones present when it is not available.
    """
    init()
    name = "cpu" if device is None else str(device)
    if name == "cuda":
        name = "cuda:0"
    present = available_devices()
    if name not in present:
        raise ValueError(f"device {device!r} is not available; present: {', '.join(present)}")
    return name


def free_memory(device: str) -> int | None:
    """Free memory (B) of a Warp device, None where it cannot be told: CUDA from Warp; the
    CPU from /proc/meminfo's MemAvailable (Linux), else from psutil where it is installed."""
    if wp.get_device(device).is_cuda:
        return int(wp.get_device(device).free_memory)
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        import psutil
    except ImportError:
        return None
    return int(psutil.virtual_memory().available)


def require_memory(need: float, device: str, what: str, cure: str) -> None:
    """ValueError "{what} {need} GB on {device}, which has {free} GB free; expected {cure}"
    where ``need`` (B) exceeds the device's free memory (nothing where that cannot be told)."""
    free = free_memory(device)
    if free is not None and need > free:
        raise ValueError(f"{what} {need / 1e9:.3g} GB on {device}, which has {free / 1e9:.3g} GB free; "
                         f"expected {cure}")


def pair_buffers(n: int, k: int, device: str) -> list:
    """Output arrays (n, k) of a closest-point kernel: q, dist, signed, normal, tangent, status."""
    shape = (n, k)
    return [
        wp.empty(shape, dtype=wp.vec3, device=device),
        wp.empty(shape, dtype=float, device=device),
        wp.empty(shape, dtype=float, device=device),
        wp.empty(shape, dtype=wp.vec3, device=device),
        wp.empty(shape, dtype=wp.vec3, device=device),
        wp.empty(shape, dtype=wp.int32, device=device),
    ]
