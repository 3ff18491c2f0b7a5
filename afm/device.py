"""Warp start-up and device choice."""

from __future__ import annotations

import functools
import logging

import warp as wp

__all__ = ["init", "resolve_device", "available_devices"]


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
