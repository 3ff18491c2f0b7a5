"""Host API of the disturbed-velocity field: evaluate v_d at many points in one launch.

>>> import afm
>>> scene = afm.load_scene("scenes/table1.toml")
>>> v = afm.velocity(scene, [[10.0, 5.0, 2.0]])          # (1, 3) m/s, formulation of the scene
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import warp as wp

from .device import cpu_threads, init, pair_buffers, resolve_device, run_parts
from .mesh import mesh_arrays as _mesh_arrays
from .kernels import field as _kf
from .kernels import geometry as _kg
from .kernels import order as _ko
from .kernels import pairs as _kp
from .kernels import starts as _ks
from .scene import (
    AXES_RANGE, EXPONENTS_RANGE, FORMULATIONS, LARGEST, Obstacle, Planner, Scene, SceneError, check_scene, is_sequence,
)
from .starts import (START_AUTO_POINTS, START_MAX_BYTES, StartInfo, build_start_table, no_start_table, obstacle_kinds,
                     start_nodes, table_bytes)

__all__ = ["FieldResult", "Field", "velocity", "closest_points", "field_params", "check_points", "scratch_buffers"]

CPU_SPLIT = 1 << 15  # points from which a CPU evaluation is split over afm.device.cpu_threads()
SCRATCH_PAIRS = 1 << 27  # (point, obstacle) scratch entries per launch (16 B each: 2 GiB)
# threads per block of the one-formulation field kernels: registers are granted per block, so
# smaller blocks fill a multiprocessor closer to its limit (H200, 10⁷ points × 7 obstacles,
# unrolled at 84 registers: 0.64 ms with 64 or 128, 0.72 ms with Warp's default 256)
FIELD_BLOCK = 128
WARM_REGISTERS = None  # register cap of the lean "afm" kernel on CUDA (benchmarks/README.md)
COLD_PAIR_THREADS = 1 << 18  # CUDA threads of kernels/pairs.py lean_pairs_kernel and cold_pairs (a CPU launch takes one;
# H100, 1.17e6 listed pairs: 2.29 ms with 2^18, 2.38 with 2^16, 3.83 with 2^14)
SORT_MIN_POINTS = 1 << 12  # sorted launches ("afm" on CUDA) from this many points
SORT_BITS = 10  # Morton key bits per axis of sorted launches (3 × 10 bits: 4 radix passes)
UNROLL_MAX_TERMS = _kf.UNROLL_TERMS  # "ifds" scenes of up to this many obstacles (no culling) get the unrolled kernel


MAX_COORDINATE = 1.0e18  # m: the float32 kernels square distances (3.4e38 is float32's largest)


def check_points(points, name: str = "points") -> np.ndarray:
    """Return ``points`` as a (N, 3) float64 array, or raise naming what was wrong."""
    try:
        arr = np.asarray(points)
    except (TypeError, ValueError):  # ragged nesting
        raise ValueError(f"expected an array of shape (N, 3) for {name!r}, but got {points!r:.80}") from None
    if arr.ndim == 1 and arr.shape[0] == 3:
        arr = arr[None, :]
    if arr.ndim == 1 and arr.shape[0] == 0:
        arr = arr.reshape(0, 3)  # no points
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"expected an array of shape (N, 3) for {name!r}, but got shape {arr.shape}")
    if not (np.issubdtype(arr.dtype, np.integer) or np.issubdtype(arr.dtype, np.floating)):
        raise TypeError(f"expected real numbers for {name!r}, but got dtype {arr.dtype}")
    arr = arr.astype(np.float64, copy=False)
    bad = ~(np.abs(arr) <= MAX_COORDINATE).all(axis=1)  # NaN too
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ValueError(f"{name!r} must be finite and within ±{MAX_COORDINATE:g} m; row {i} is {arr[i].tolist()} "
                         f"({int(bad.sum())} such rows)")
    return arr


def check_point(value, name: str) -> np.ndarray:
    """Return one point [x, y, z] (m) as a (3,) float64 array, or raise naming what was wrong."""
    arr = check_points(value, name)
    if arr.shape[0] != 1:
        raise ValueError(f"expected one point [x, y, z] (m) for {name!r}, but got shape {np.shape(value)}")
    return arr[0]


def field_params(scene: Scene, planner: Planner | None = None) -> _kf.FieldParams:
    """The kernel's parameter struct for a scene (and an optional planner override)."""
    pl = planner or scene.planner
    prm = _kf.FieldParams()
    prm.goal = wp.vec3(*scene.goal)
    prm.speed = float(scene.uav.speed)
    prm.d0 = float(scene.uav.safety_radius)
    prm.rho0 = float(pl.rho0)
    prm.sigma0 = float(pl.sigma0)
    prm.inv_rho0 = 1.0 / prm.rho0
    prm.inv_sigma0 = 1.0 / prm.sigma0
    prm.lambda0 = float(pl.lambda0)
    prm.theta = float(pl.theta)
    prm.cos_theta = math.cos(pl.theta)
    prm.sin_theta = math.sin(pl.theta)
    prm.formulation = FORMULATIONS.index(pl.formulation)
    prm.cull = int(pl.nearest)
    return prm


def terms_used(count: int, mesh_count: int, nearest: int) -> int:
    """Obstacle terms a kernel thread combines: all, or the ``nearest`` superquadrics + meshes.

    Raises ValueError where culling cannot hold the meshes beside the nearest superquadrics.
    """
    if 0 < nearest < count and nearest + mesh_count > _kf.LOCAL_TERMS:
        raise ValueError(f"planner.nearest = {nearest} with {mesh_count} mesh obstacles: culling holds at most "
                         f"{_kf.LOCAL_TERMS} terms per point (meshes are never culled); expected nearest <= "
                         f"{_kf.LOCAL_TERMS - mesh_count}")
    return (min(count, nearest) if nearest > 0 else count) + mesh_count


def obstacle_array(rows: np.ndarray, device: str) -> wp.array:
    """(K, 10) obstacle rows on a device, one ``obstacle_row`` each (one zero row where K = 0:
    Warp arrays may not be empty where kernels take them)."""
    rows = np.asarray(rows, np.float32).reshape(-1, _kg.OBSTACLE_COLUMNS)
    if not len(rows):
        rows = np.zeros((1, _kg.OBSTACLE_COLUMNS), np.float32)
    return wp.array(rows, dtype=_kg.obstacle_row, device=device)


def obstacle_table(rows: np.ndarray):
    """The first LOCAL_TERMS obstacle rows (K, 10) and their reciprocal semi-axes (1/m) as a
    kernel argument (kernels/field.py obstacle_table; zero rows beyond K)."""
    tab = np.zeros((_kf.LOCAL_TERMS, _kf.TABLE_COLUMNS), np.float32)
    k = min(len(rows), _kf.LOCAL_TERMS)
    tab[:k, :10] = rows[:k]
    # in float32, as load_obstacle divides (the same reciprocals on the CPU)
    tab[:k, 10:13] = np.float32(1.0) / np.asarray(rows[:k, 3:6], np.float32)
    return _kf.obstacle_table(tab)


def ellipsoid_mask(rows: np.ndarray) -> int:
    """Bit k set where row k is an ellipsoid (exponents 1, no taper): kernels/field.py table_ifds_terms."""
    rows = np.asarray(rows)
    ell = np.all(rows[:, 6:9] == 1.0, axis=1) & (rows[:, 9] == 0.0)
    return int(sum(1 << k for k in np.flatnonzero(ell)))


def scratch_buffers(n: int, count: int, mesh_count: int, nearests, device: str, *, warm: bool = True):
    """(terms, warm) device buffers for n threads: a scratch row per thread only where more
    terms than a thread holds are combined, a warm-start row only where asked for and every
    obstacle is evaluated (no culling); (1, 1) placeholders otherwise."""
    wide = any(terms_used(count, mesh_count, m) > _kf.LOCAL_TERMS for m in nearests)
    full = warm and any(m == 0 or m >= count for m in nearests)
    terms = wp.empty((n, max(count + mesh_count, 1)) if wide else (1, 1), dtype=wp.vec4, device=device)
    warm = wp.empty((n, max(count, 1)) if full else (1, 1), dtype=_kf.warm_entry, device=device)
    return terms, warm


def pair_slots(rows: np.ndarray, device: str):
    """The passes over pairs' plan for superquadric rows (K, 10) (kernels/pairs.py,
    kernels/trace_pairs.py): [(kind, obstacle rows, their pair rows)] (one solve launch per
    kind of solver, device int32 arrays), the obstacle of each pair row (every row but the
    spheres, in order) and the mask of sphere rows (closed form in the combination)."""
    sphere, revolution = obstacle_kinds(rows)
    solved = np.flatnonzero(~sphere)
    plan = []
    for kind, mine in ((_kp.KIND_REVOLUTION, revolution[solved]), (_kp.KIND_GENERAL, ~revolution[solved])):
        if mine.any():
            plan.append((kind, wp.array(solved[mine].astype(np.int32), dtype=wp.int32, device=device),
                         wp.array(np.flatnonzero(mine).astype(np.int32), dtype=wp.int32, device=device)))
    obstacle = wp.array(solved.astype(np.int32), dtype=wp.int32, device=device)
    return plan, obstacle, int(sum(1 << int(k) for k in np.flatnonzero(sphere)))


def morton_grid(bounds, bits: int) -> tuple:
    """kernels/order.py morton_order's (lo, scale, top) for the box ``bounds`` (lo, hi) m,
    ``bits`` per axis."""
    lo, hi = (np.asarray(b, dtype=np.float64) for b in bounds)
    return wp.vec3(*lo), wp.vec3(*((1 << bits) / (hi - lo))), (1 << bits) - 1


def morton_sort(points: wp.array, n: int, grid: tuple, bits: int, keys: wp.array, order: wp.array, device: str) -> None:
    """order[:n]: points[:n] sorted by Morton key on ``grid`` (morton_grid), ties in their
    order; ``keys``, ``order``: 2n int32 each (Warp's radix sort)."""
    wp.launch(_ko.morton_order, dim=n, inputs=[points, *grid], outputs=[keys, order], device=device)
    wp.utils.radix_sort_pairs(keys, order, n, end_bit=3 * bits)


@dataclass(frozen=True)
class FieldResult:
    """v_d at N points: ``velocity`` (N, 3) m/s; ``nonconverged`` (N,) distance solves that missed."""

    velocity: np.ndarray
    nonconverged: np.ndarray

    @property
    def all_converged(self) -> bool:
        return not bool(self.nonconverged.any())


class Field:
    """A scene's field on one device: obstacles uploaded once, evaluated many times.

    ``formulation`` overrides the scene planner's ("afm" or "ifds"). ``unroll``: "ifds" over
    superquadrics alone with a kernel compiled for this scene's number of terms (loops
    unrolled, the terms in registers, no local memory, the obstacles a kernel argument).
    None (default): for at most UNROLL_MAX_TERMS obstacles without culling (at K = 7: 4.4× the
    loop kernel on an H200, 1.3× on one CPU thread; with culling to 16 terms about as fast as
    the loops on an H100: benchmarks/README.md), else off. One small module per number of terms and of ellipsoids
    among them (1-2 s to compile on a laptop's CPU, on first use).

    "afm" over superquadrics: ``starts`` builds start tables for the distance solves
    (afm/starts.py; "auto": from START_AUTO_POINTS points in one launch); ``sort`` takes the
    points in Morton order (None: on CUDA, but for the passes over pairs); ``split`` (None:
    on), with start tables and at most UNROLL_MAX_TERMS obstacles without culling, evaluates
    in passes over pairs (kernels/pairs.py: the solves one thread per pair, then the
    combination per point). ``self.sort`` and ``self.split`` tell whether they can apply to
    this field (the passes once it has start tables).
    """

    def __init__(self, scene: Scene, *, device: str | None = None, formulation: str | None = None,
                 unroll: bool | None = None, starts: bool | int | str = "auto", sort: bool | None = None,
                 split: bool | None = None):
        init()
        if formulation is not None and formulation not in FORMULATIONS:
            raise ValueError(f"unknown formulation {formulation!r}; valid: {', '.join(FORMULATIONS)}")
        for name, value in (("unroll", unroll), ("sort", sort), ("split", split)):
            if value is not None and not isinstance(value, (bool, np.bool_)):
                raise ValueError(f"{name}={value!r}; expected True, False or None")
        self.scene = check_scene(scene)
        self.device = resolve_device(device)
        planner = scene.planner if formulation is None else scene.replace(planner={"formulation": formulation}).planner
        self.planner = planner
        self.params = field_params(scene, planner)
        rows = scene.obstacle_rows.astype(np.float32)
        self.count = rows.shape[0]
        self.rows = obstacle_array(rows, self.device)
        self.table = None  # the unrolled kernel's obstacle_table
        self.mesh_ids, self.mesh_rows, self.mesh_count = _mesh_arrays(scene.meshes, self.device)
        self._scratch = None
        self.wide = terms_used(self.count, self.mesh_count, planner.nearest) > _kf.LOCAL_TERMS
        self.local = None
        self.unrolled = False
        if self.mesh_count == 0 and not self.wide:
            self.local = _kf.eval_velocity_afm if planner.formulation == "afm" else _kf.eval_velocity_ifds
            culled = 0 < planner.nearest < self.count
            if unroll is None:
                unroll = not culled and self.count <= UNROLL_MAX_TERMS
            if unroll and planner.formulation == "ifds" and self.count > 0:
                # ellipsoids compile without the general exponent code (the culled kernel
                # reads self.rows instead)
                self.table = obstacle_table(rows)
                mask = 0 if culled else ellipsoid_mask(rows)
                self.local = _kf.ifds_unrolled_kernel(planner.nearest if culled else self.count, culled, mask)
                self.unrolled = True
        # "afm" start tables (afm/starts.py) for the one-formulation kernel
        self.start_nodes = start_nodes(starts)
        self._start_auto = isinstance(starts, str)
        self.starts = no_start_table(self.device)
        self.start_info = None  # StartInfo once built
        if starts is not False and not self._start_auto and self._tabulates():
            self.build_starts()
        # passes over pairs ("afm", start tables, few obstacles, no culling): the solved rows,
        # the sphere rows' mask and the combining kernel; the pair buffers per CPU thread
        if split is None:
            split = True
        self.split = (bool(split) and self._tabulates() and self.count <= UNROLL_MAX_TERMS
                      and not 0 < planner.nearest < self.count)
        # "afm" on CUDA in one pass: points taken in Morton order (coherent branches in the
        # distance solves: 1.5-2x on an H100); sort=None leaves the passes over pairs unsorted
        # (10^7 points, Table 1: 7.26 ms against 7.73 sorted, benchmarks/README.md)
        self._sort_default = sort is None
        if sort is None:
            sort = self.device != "cpu"
        self.sort = bool(sort) and self.local is not None and not self.unrolled and planner.formulation == "afm"
        self._order = None  # (keys, order) of 2 n entries each
        lo, hi = (np.asarray(b, dtype=np.float64) for b in scene.bounds)
        self._bounds = (lo, hi)
        self.sort_bits = SORT_BITS  # Morton key bits per axis (1..10)
        self._morton = None  # (bits, morton_grid of the bounds)
        self._none = wp.zeros(1, dtype=wp.int32, device=self.device)  # an unused int array argument
        self._todo = None  # (points left by the lean kernel, their count per CPU thread)
        # CUDA register cap of the lean "afm" kernel, or of the solve kernels of two passes (None: none)
        self.warm_registers = WARM_REGISTERS
        # passes over pairs (kernels/pairs.py): one start per pair first, cells of mixed answers
        # listed for the second pass (benchmarks/README.md)
        self.single_start = True
        # points per launch: a scratch of (points × obstacles) stays within SCRATCH_PAIRS
        self.chunk = max(1 << 16, SCRATCH_PAIRS // max(self.count + self.mesh_count, 1)) if self.wide else 1 << 24
        self._pairs = {}  # CPU thread -> (pair_terms, bad, lean lists, cold list, counts): _pair_buffers
        if self.split:
            # (kind, obstacle rows, their pair rows) per launch; pair row -> obstacle
            self._solve, self._pair_obstacle, spheres = pair_slots(rows, self.device)
            self._combine = _kp.combine_pairs_kernel(self.count, spheres)
            self.table = obstacle_table(rows)
            # the pair buffers (24 B per pair) within SCRATCH_PAIRS' bytes per launch
            self.chunk = min(self.chunk, max(1 << 16, SCRATCH_PAIRS * 16 // (24 * max(self._pair_obstacle.shape[0], 1))))

    def _tabulates(self) -> bool:
        """Whether start tables serve this field: "afm" through the one-formulation kernel."""
        return self.local is not None and not self.unrolled and self.planner.formulation == "afm" and self.count > 0

    def _auto_starts(self, n: int) -> bool:
        """Whether "auto" builds the tables at a launch of n points (within START_MAX_BYTES)."""
        return (self._start_auto and n >= START_AUTO_POINTS and self._tabulates()
                and table_bytes(self.scene.obstacle_rows, self.start_nodes) <= START_MAX_BYTES)

    def build_starts(self) -> StartInfo:
        """Build the start tables now (over the scene's bounds, ``start_nodes`` per axis)."""
        self.starts, self.start_info = build_start_table(self.scene.obstacle_rows, self.rows, self.scene.bounds,
                                                         self.device, self.start_nodes)
        self._start_auto = False
        return self.start_info

    def _sorted(self, points: wp.array, s: int, e: int):
        """[order, 1]: points s..e-1 sorted by Morton key over the scene's bounds; [empty, 0]
        where this field does not sort (or for a CPU thread's part)."""
        n = e - s
        pairs = self.split and self.starts.n > 0  # the passes over pairs will run
        if not self.sort or (pairs and self._sort_default) or s != 0 or e != points.shape[0] or n < SORT_MIN_POINTS:
            return [self._none, 0]
        if self._order is None or self._order[0].shape[0] < 2 * n:
            self._order = tuple(wp.empty(2 * n, dtype=wp.int32, device=self.device) for _ in range(2))
        keys, order = self._order
        b = int(self.sort_bits)
        if not 1 <= b <= _ko.MORTON_BITS // 3:
            raise ValueError(f"sort_bits must be in 1..{_ko.MORTON_BITS // 3}, got {self.sort_bits!r}")
        if self._morton is None or self._morton[0] != b:
            self._morton = (b, morton_grid(self._bounds, b))
        morton_sort(points, n, self._morton[1], b, keys, order, self.device)
        return [order, 1]

    def _pair_buffers(self, n: int, t: int):
        """(pair_terms (solved rows, n), bad (n,), the lists of pairs in mixed cells (solved rows
        × n, a part per kind) and for the cold solve (as long), their counts (cold, then one per
        kind)) of CPU thread t (0 on CUDA), grown as needed; views of n entries."""
        have = self._pairs.get(t)
        rows = self._pair_obstacle.shape[0]
        if have is None or have[1].shape[0] < n:
            dev = self.device
            have = (wp.empty((rows, n), dtype=wp.vec4, device=dev), wp.empty(n, dtype=wp.int32, device=dev),
                    wp.empty(rows * n, dtype=wp.int32, device=dev), wp.empty(rows * n, dtype=wp.int32, device=dev),
                    wp.empty(1 + len(self._solve), dtype=wp.int32, device=dev))
            self._pairs[t] = have
        if have[1].shape[0] == n:
            return have
        pt, bad, todo, left, counts = have
        return pt[:, :n], bad[:n], todo[:rows * n], left[:rows * n], counts

    def _buffers(self, n: int):
        if self._scratch is None or (self.wide and self._scratch[0].shape[0] < n):
            # no warm starts: every evaluation solves its distances cold
            self._scratch = scratch_buffers(n, self.count, self.mesh_count, (self.planner.nearest,), self.device, warm=False)
        return self._scratch

    def launch(self, points: wp.array, v_out: wp.array, bad_out: wp.array, *, threads: int = 1) -> None:
        """Evaluate on device arrays (no transfers); ``points`` at most ``self.chunk`` long.

        On the CPU, ``threads`` > 1 splits the points over that many concurrent launches
        (Warp runs one CPU launch on one thread; launches from several threads overlap).
        """
        n = points.shape[0]
        if self._auto_starts(n):
            self.build_starts()
        terms, warm = self._buffers(n)
        threads = max(1, min(int(threads), n)) if self.device == "cpu" else 1

        def part(a: wp.array, s: int, e: int) -> wp.array:
            return a if s == 0 and e == a.shape[0] else a[s:e]  # a view costs ~8 µs of host time

        lean = self.starts.n > 0 and not self.unrolled and self.local is not None
        if lean and not self.split and (self._todo is None or self._todo[0].shape[0] < n or self._todo[1].shape[0] < threads):
            self._todo = (wp.empty(n, dtype=wp.int32, device=self.device), wp.zeros(threads, dtype=wp.int32, device=self.device))

        def run(s: int, e: int, t: int = 0) -> None:
            if self.local is not None:
                # superquadrics alone, every term in the thread: the one-formulation kernel
                pts, vo, bo = part(points, s, e), part(v_out, s, e), part(bad_out, s, e)
                out = dict(outputs=[vo, bo], device=self.device, block_dim=FIELD_BLOCK)
                if self.unrolled:
                    wp.launch(self.local, dim=e - s, inputs=[pts, self.rows, self.table, self.count, self.params], **out)
                    return
                head = [pts, self.rows, self.count, self.params, self.starts]
                order, ordered = self._sorted(points, s, e)
                if not lean:
                    wp.launch(self.local, dim=e - s, inputs=[*head, order, self._none, ordered, self._none, self._none], **out)
                    return
                if self.split:
                    self._launch_pairs(pts, vo, bo, order, ordered, t)
                    return
                # start tables: the warm solves alone (lean kernel), then the full kernel on the
                # points it left (a solve that did not converge, or no start)
                todo = part(self._todo[0], s, e)
                count = self._todo[1][t:t + 1]
                count.zero_()
                wp.launch(_kf.afm_warm_kernel(self.warm_registers), dim=e - s,
                          inputs=[*head, order, self._none, ordered, todo, count], **out)
                wp.launch(self.local, dim=e - s, inputs=[*head, todo, count, 2, self._none, self._none], **out)
                return
            wp.launch(
                _kf.eval_velocity,
                dim=e - s,
                inputs=[part(points, s, e), self.rows, self.count, self.mesh_ids, self.mesh_rows, self.mesh_count,
                        self.params, part(terms, s, e) if self.wide else terms, warm, self.starts],
                outputs=[part(v_out, s, e), part(bad_out, s, e)],
                device=self.device,
                block_dim=FIELD_BLOCK,  # one module variant for the three kernels of kernels/field.py
            )

        run_parts(n, threads, run)

    def _launch_pairs(self, pts: wp.array, vo: wp.array, bo: wp.array, order: wp.array, ordered: int, t: int) -> None:
        """Start tables, in passes over pairs (kernels/pairs.py): the warm solves per kind (in
        ``order`` where ordered = 1), the pairs they left from every start in their cells,
        then as the full kernel solves them, the combination."""
        n, dev = pts.shape[0], self.device
        pt, bad, todo, left, counts = self._pair_buffers(n, t)
        bad.zero_()
        counts.zero_()
        cold = counts[0:1]
        lean = []  # per kind: its list of pairs in mixed cells and their count
        first = 0
        for q, (kind, solved, pair_rows) in enumerate(self._solve):
            mine = todo[first:first + solved.shape[0] * n]
            first += solved.shape[0] * n
            lean.append((kind, mine, counts[1 + q:2 + q]))
            wp.launch(_kp.solve_pairs_kernel(kind, self.warm_registers, self.single_start), dim=(solved.shape[0], n),
                      inputs=[pts, self.rows, self.params, self.starts, solved, pair_rows, order, ordered, pt, mine,
                              lean[-1][2], left, cold], device=dev, block_dim=FIELD_BLOCK)
        threads = COLD_PAIR_THREADS if dev != "cpu" else 1
        head = [pts, self.rows, self.params, self.starts, self._pair_obstacle]
        if self.single_start:
            for kind, mine, count in lean:
                wp.launch(_kp.lean_pairs_kernel(kind), dim=threads, device=dev,
                          inputs=[*head, mine, count, threads, pt, bad, left, cold])
        wp.launch(_kp.cold_pairs, dim=threads, device=dev, inputs=[*head, left, cold, threads, pt, bad, self._none, self._none])
        wp.launch(self._combine, dim=n, inputs=[pts, self.table, self.params, pt, bad], outputs=[vo, bo], device=dev,
                  block_dim=FIELD_BLOCK)

    def evaluate(self, points) -> FieldResult:
        """v_d (m/s) at ``points`` (N, 3) m: one launch for up to 2²⁴ points (up to
        SCRATCH_PAIRS / K where more than LOCAL_TERMS terms need a scratch), more beyond."""
        pts = check_points(points)
        n = pts.shape[0]
        v = np.empty((n, 3), dtype=np.float32)
        bad = np.empty(n, dtype=np.int32)
        chunk = self.chunk
        for s in range(0, n, chunk):
            e = min(n, s + chunk)
            p = wp.array(pts[s:e].astype(np.float32), dtype=wp.vec3, device=self.device)
            vo = wp.empty(e - s, dtype=wp.vec3, device=self.device)
            bo = wp.empty(e - s, dtype=wp.int32, device=self.device)
            self.launch(p, vo, bo, threads=cpu_threads() if e - s >= CPU_SPLIT else 1)
            v[s:e] = vo.numpy()
            bad[s:e] = bo.numpy()
        return FieldResult(v, bad)


def velocity(scene: Scene, points, *, formulation: str | None = None, device: str | None = None) -> np.ndarray:
    """The disturbed velocity v_d (m/s), shape (N, 3), at ``points`` (N, 3) m."""
    return Field(scene, device=device, formulation=formulation).evaluate(points).velocity


@dataclass(frozen=True)
class ClosestResult:
    """Per (point, obstacle): closest point ``q`` (N, K, 3) m, ``dist`` D* (N, K) m,
    ``signed`` (N, K) m (negative inside), unit outward ``normal`` (N, K, 3), tangent
    ``fu`` = ∂Q/∂u (N, K, 3) m/rad, ``status`` (N, K): 0 converged, 1 not converged."""

    q: np.ndarray
    dist: np.ndarray
    signed: np.ndarray
    normal: np.ndarray
    fu: np.ndarray
    status: np.ndarray


def obstacle_rows_of(obstacles) -> np.ndarray:
    """The (K, 10) float64 kernel rows of a Scene, an Obstacle, a sequence of them, or a rows
    array (checked: finite, semi-axes and exponents > 0, taper > -1)."""
    if isinstance(obstacles, Scene):
        return obstacles.obstacle_rows.astype(np.float64)
    if isinstance(obstacles, Obstacle):
        obstacles = [obstacles]
    if not isinstance(obstacles, np.ndarray) and is_sequence(obstacles):
        obstacles = list(obstacles)
    if isinstance(obstacles, list) and all(isinstance(o, Obstacle) for o in obstacles):
        return np.stack([o.row() for o in obstacles]).astype(np.float64) if obstacles else np.zeros((0, 10))
    if not isinstance(obstacles, np.ndarray) or not np.issubdtype(obstacles.dtype, np.number):
        raise TypeError("expected obstacles as a Scene, an Obstacle, a sequence of Obstacle or a (K, 10) array of "
                        f"kernel rows, but got {type(obstacles).__name__}")
    rows = np.asarray(obstacles, dtype=np.float64)
    if rows.ndim != 2 or rows.shape[1] != _kg.OBSTACLE_COLUMNS:
        raise ValueError(f"expected obstacle rows of shape (K, 10), but got shape {rows.shape}")
    a, d = _kg.COL_A, _kg.COL_D
    (alo, ahi), (elo, ehi) = AXES_RANGE, EXPONENTS_RANGE
    bad = ~((np.abs(rows[:, :a]) <= LARGEST).all(axis=1) & ((rows[:, a:d] >= alo) & (rows[:, a:d] <= ahi)).all(axis=1)
            & ((rows[:, d:d + 3] >= elo) & (rows[:, d:d + 3] <= ehi)).all(axis=1)
            & (rows[:, _kg.COL_K] > -1) & (rows[:, _kg.COL_K] <= LARGEST))  # NaN fails every test
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ValueError(f"obstacle row {i} is {rows[i].tolist()}; expected a centre within ±{LARGEST:g} m, "
                         f"semi-axes in [{alo:g}, {ahi:g}] m, exponents in [{elo:g}, {ehi:g}] and a finite taper > -1 "
                         "(centre, axes, exponents, taper)")
    return rows


def closest_points(points, obstacles, *, device: str | None = None, starts: int | None = None,
                   box=None) -> ClosestResult:
    """Shortest distance from each point to each obstacle by Gauss-Newton (Section 2).

    ``obstacles``: a Scene, a sequence of Obstacle, or a (K, 10) array of kernel rows.
    Superquadrics only: a scene's meshes are queried by :func:`afm.mesh_closest_points`.
    ``starts`` = n: start the solves from start tables of n nodes per axis (afm/starts.py) over
    ``box`` ((lo, hi), m; a Scene's bounds by default); None: every solve cold.
    """
    init()
    dev = resolve_device(device)
    pts = check_points(points)
    rows = obstacle_rows_of(obstacles)
    n, k = pts.shape[0], rows.shape[0]
    shape2 = (n, k)
    if starts is None or starts is False:
        if box is not None:
            raise ValueError(f"box={box!r} is used only with starts (start tables over the box)")
        starts = None
    else:
        starts = start_nodes(starts)
        if box is None:
            if not isinstance(obstacles, Scene):
                raise ValueError("closest_points with starts needs box=(lo, hi) (m) unless obstacles is a Scene")
            box = obstacles.bounds
        if not is_sequence(box) or len(box) != 2 or not np.all(check_point(box[0], "box[0]") < check_point(box[1], "box[1]")):
            raise ValueError(f"expected box=(lo, hi), two points [x, y, z] (m) with lo < hi, but got {box!r}")
    outs = pair_buffers(n, k, dev)
    if n and k:
        pw = wp.array(pts.astype(np.float32), dtype=wp.vec3, device=dev)
        rw = obstacle_array(rows, dev)
        st = no_start_table(dev) if starts is None else build_start_table(rows, rw, box, dev, starts)[0]
        wp.launch(_ks.find_closest, dim=shape2, inputs=[pw, rw, st], outputs=outs, device=dev)
    q, d, s, nrm, fu, st = (o.numpy() for o in outs)
    return ClosestResult(q, d, s, nrm, fu, st)


__all__ += ["ClosestResult", "SceneError"]
