"""Start tables for the "afm" field's distance solves (kernels/starts.py).

>>> f = afm.Field(scene, starts=True)           # build the tables now, over the scene's bounds
>>> f.start_info                                 # nodes, obstacles, build time, smooth cells

A table costs one cold solve per node (``n``³ per obstacle that is not a sphere) and pays
off when many more points than that are evaluated: ``Field(starts="auto")`` (the default)
builds tables at the first launch of at least START_AUTO_POINTS points.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import warp as wp

from .kernels import starts as _ks

__all__ = ["START_NODES", "STEP_START_NODES", "STEP_START_POINTS", "START_AUTO_POINTS", "START_MAX_BYTES", "table_bytes", "StartInfo", "build_start_table", "no_start_table", "table_obstacles"]

START_NODES = 48  # nodes per axis of a table (110,592 per obstacle)
STEP_START_NODES = 144  # the stepped tracer's on CUDA from STEP_START_POINTS seed-steps, where they fit
# (afm.paths.prepare_batch): H200, Table 1, 10^5 seeds: prepare_batch 256 ms against 28 ms at 48 nodes, 0.28 ns faster
# per seed-step (10^5 x 1000: 96.0 -> 68.0 ms), so they pay for themselves in one launch from ~8e8
STEP_START_POINTS = 1 << 30
START_AUTO_POINTS = 1 << 21  # "auto": build at the first launch of at least this many points
START_MAX_BYTES = 1 << 30  # largest table set built (16 B per node); "auto" builds none beyond


@dataclass(frozen=True)
class StartInfo:
    """What a table build did: nodes per axis, obstacles tabulated (their indices), seconds of
    the build (launch + synchronize), fractions of cells that start a solve (smooth) and of
    those that also check a cone's other kind of minimum (mixed)."""

    n: int
    obstacles: tuple[int, ...]
    seconds: float
    smooth: float
    mixed: float


def obstacle_kinds(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(sphere, revolution) masks of obstacle rows, as kernels/geometry.py is_sphere and
    is_revolution tell them apart (spheres are of revolution too); in float32, the rows'
    values as the device holds them."""
    rows = np.asarray(rows)
    revolution = (rows[:, 3] == rows[:, 4]) & (rows[:, 6] == 1.0) & (rows[:, 7] == 1.0)
    sphere = revolution & (rows[:, 4] == rows[:, 5]) & (rows[:, 8] == 1.0) & (rows[:, 9] == 0.0)
    return sphere, revolution


def table_obstacles(rows: np.ndarray) -> list[int]:
    """Obstacles that get a table: all but spheres (closed form)."""
    return [int(k) for k in np.nonzero(~obstacle_kinds(rows)[0])[0]]


def start_nodes(starts) -> int:
    """Nodes per axis that a ``starts`` argument asks for (True, False, "auto": START_NODES;
    an integer >= 2: itself); ValueError for anything else."""
    if isinstance(starts, bool) or (isinstance(starts, str) and starts == "auto"):
        return START_NODES
    if isinstance(starts, (int, np.integer)) and starts >= 2:
        return int(starts)
    raise ValueError(f"starts={starts!r}; expected True, False, \"auto\" or nodes per axis (an integer >= 2)")


def table_bytes(rows: np.ndarray, n: int) -> int:
    """Device memory (B) of the tables of ``rows`` at n nodes per axis."""
    return len(table_obstacles(rows)) * int(n) ** 3 * 16


def no_start_table(device: str) -> _ks.StartTable:
    """A StartTable with no tables (every solve cold)."""
    st = _ks.StartTable()
    st.nodes = wp.zeros(1, dtype=wp.vec4, device=device)
    st.grid = wp.zeros(1, dtype=_ks.grid_row, device=device)
    st.slot = wp.full(1, -1, dtype=wp.int32, device=device)
    st.n = 0
    return st


def _grid_rows(rows: np.ndarray, ks: list[int], lo, hi, n: int) -> np.ndarray:
    g = np.zeros((len(ks), _ks.GRID_COLUMNS), dtype=np.float64)
    for s, k in enumerate(ks):
        c = rows[k, 0:3].astype(np.float64)
        L = float(np.max(rows[k, 3:6]))
        a = np.arcsinh((np.asarray(lo) - c) / L)
        b = np.arcsinh((np.asarray(hi) - c) / L)
        pad = 1e-4 * (b - a)  # the box's faces inside the grid despite float32 rounding
        a, b = a - pad, b + pad
        d = (b - a) / (n - 1)
        g[s] = [*a, *(1.0 / d), *d, L]
    return g


def build_start_table(rows: np.ndarray, rows_wp: wp.array, box, device: str, n: int = START_NODES):
    """Tables of every obstacle but spheres over ``box`` ((lo, hi), m) with ``n`` nodes per
    axis; returns the StartTable and a StartInfo. ``rows``: the scene's obstacle rows (K, 10)."""
    n = int(n)
    if n < 2:
        raise ValueError(f"start table nodes per axis: {n}; expected an integer >= 2")
    lo, hi = (np.asarray(b, dtype=np.float64) for b in box)
    if lo.shape != (3,) or hi.shape != (3,) or not np.all(np.isfinite(lo) & np.isfinite(hi) & (hi > lo)):
        raise ValueError(f"start table box {box!r}; expected ((x, y, z) min, (x, y, z) max) with min < max")
    rows = np.asarray(rows, dtype=np.float64)
    if table_bytes(rows, n) > START_MAX_BYTES:
        raise ValueError(f"start tables of {len(table_obstacles(rows))} obstacles at {n}³ nodes need "
                         f"{table_bytes(rows, n) / 2**20:.0f} MiB; expected at most START_MAX_BYTES = "
                         f"{START_MAX_BYTES / 2**20:.0f} MiB (fewer nodes per axis, or starts=False)")
    ks = table_obstacles(rows)
    if not ks:
        return no_start_table(device), StartInfo(n, (), 0.0, math.nan, math.nan)
    t0 = time.perf_counter()
    nodes = n ** 3
    grid = wp.array(_grid_rows(rows, ks, lo, hi, n).astype(np.float32), dtype=_ks.grid_row, device=device)
    obstacle = wp.array(np.asarray(ks, dtype=np.int32), dtype=wp.int32, device=device)
    raw = wp.empty((len(ks), nodes), dtype=wp.vec4, device=device)
    wp.launch(_ks.solve_nodes, dim=(len(ks), nodes), inputs=[rows_wp, obstacle, grid, n], outputs=[raw], device=device)
    table = wp.empty(len(ks) * nodes, dtype=wp.vec4, device=device)
    wp.launch(_ks.mark_cells, dim=(len(ks), nodes), inputs=[rows_wp, obstacle, raw, grid, n], outputs=[table], device=device)
    slot = np.full(rows.shape[0], -1, dtype=np.int32)
    slot[ks] = np.arange(len(ks), dtype=np.int32)
    st = _ks.StartTable()
    st.nodes = table
    st.grid = grid
    st.slot = wp.array(slot, dtype=wp.int32, device=device)
    st.n = n
    wp.synchronize_device(device)
    seconds = time.perf_counter() - t0
    flags = table.numpy()[:, 3].reshape(len(ks), n, n, n)[:, :-1, :-1, :-1]
    return st, StartInfo(n, tuple(ks), seconds, float((flags > 0).mean()), float((flags > 1.5).mean()))
