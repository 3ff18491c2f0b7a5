"""Warp start-up and device choice."""

from __future__ import annotations

import functools
import logging

import warp as wp

__all__ = ["init", "resolve_device", "available_devices", "pair_buffers"]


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
