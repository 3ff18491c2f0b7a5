"""Planned paths: streamlines of the disturbed flow, traced for many seeds in one launch.

>>> import afm
>>> scene = afm.load_scene("scenes/table1.toml")
>>> path = afm.plan(scene)                  # one path, start to goal
>>> path.status.name, round(path.length, 2)
>>> fam = afm.trace(scene, seeds)           # many seeds (S, 3), one launch
"""

from __future__ import annotations

import dataclasses
import enum
from dataclasses import dataclass, field

import numpy as np
import warp as wp

from .device import cpu_threads, init, require_memory, resolve_device, run_parts
from .field import (SORT_BITS, UNROLL_MAX_TERMS, check_points, ellipsoid_mask, field_params, morton_grid, morton_sort,
                    obstacle_array, obstacle_table, pair_slots, scratch_buffers)
from .mesh import mesh_arrays
from .starts import (START_AUTO_POINTS, START_MAX_BYTES, STEP_START_NODES, STEP_START_POINTS, StartInfo,
                     build_start_table, no_start_table, obstacle_kinds, start_nodes, table_bytes)
from .kernels import trace as _kt
from .kernels import trace_pairs as _ktp
from .kernels.pairs import KIND_GENERAL, KIND_REVOLUTION
from .kernels.field import FieldParams
from .scene import INTEGRATORS, MAX_STEPS, UAV, Planner, Scene, SceneError, check_scene, is_integer, is_real, known_fields

__all__ = ["Status", "Path", "TraceResult", "plan", "trace", "trace_batch", "MESSAGES"]


STALL_WINDOW_LENGTH = 10.0  # m of flight (C·Δt·steps) per progress window
STALL_WINDOW_MAX = 2**31 - 1  # steps per window: an int32
FLIGHT_MAX = 1.0e30  # m per step: positions are float32
STALL_FRACTION = 0.05  # a window must bring the UAV this fraction of its flight closer
STEP_CHUNK = 32  # stepped tracing: rounds of launches between reads of the live-path count (even: StepPairs)
# prepare_batch's inputs with a row per path (the seeds, their variants, the scratch and warm
# rows where allocated: placeholders of one row otherwise): a CPU thread's part takes its rows
PER_PATH_INPUTS = (0, 7, 9, 10)
# threads per block of step_light: registers are granted per block, so that smaller blocks fill
# a multiprocessor closer to its limit (H200, Table 1, 10⁵ × 1,000, the kernel's own time
# before the tracer's fast math: 62 ms with 64, 70 ms with Warp's default 256; step_clear's
# was longer with 64: 318 against 270 ms)
STEP_BLOCK = 64
# threads per multiprocessor of the stepped tracer's heavy kernels (step_clear, step_full: 255
# registers, so one block of 256 per multiprocessor): their launches take at most this many per
# multiprocessor, each thread looping over its share of the hand-off list, instead of one
# thread per path, mostly idle (a launch of 10⁵ such threads cost ~7 µs per step on an H100)
HEAVY_THREADS_PER_SM = 256
LISTED_THREADS_PER_SM = 256  # CUDA threads per multiprocessor of the stepped launches over listed pairs (StepPairs)
# threads per block of the stepped "afm" tracer's launches over pairs on a GPU (StepPairs.block)
PAIR_BLOCK = 64
# registers per thread of its solve launches, per kind, and of its combination on a GPU
# (StepPairs.registers, .combine_registers; None: the compiler's choice). At 80 the surfaces of
# revolution's solves (94 by choice, sm_90) spill 48 B and the combination (96) 40 B, and each
# fits 24 warps per multiprocessor instead of 20: the combination's 10⁵ threads in one wave,
# the revolution solves' 2·10⁵ in two (H100, Warp 1.20.1, the trace benchmark: 51.0 → 48.1 ms;
# the elliptic cone's at 128, 88 B, slower: 51.9)
PAIR_REGISTERS = {KIND_REVOLUTION: 80, KIND_GENERAL: None}
COMBINE_REGISTERS = 80
CLEARANCE_ITEMS = 8  # least clearance: room for this many listed solves per path and pass (grown when short)
LIGHT_STEPS = 8  # stepped tracing: steps a path takes per step_light launch while none needs a solve (H100: 1, 4, 8: 36.7, 19.6, 17.3 ms of step_light in the trace benchmark)


def check_flight(speed: float, step: float) -> float:
    """The flight per step C·Δt (m), or ValueError where the tracer cannot hold it."""
    flight = speed * step  # m per step
    if not STALL_WINDOW_LENGTH / STALL_WINDOW_MAX <= flight <= FLIGHT_MAX:
        raise ValueError(f"uav.speed × step = {speed:g} m/s × {step:g} s = {flight:.3g} m per step; expected "
                         f"{STALL_WINDOW_LENGTH / STALL_WINDOW_MAX:.3g}..{FLIGHT_MAX:g} m (the stall test counts "
                         f"the steps of {STALL_WINDOW_LENGTH:g} m of flight in an int32)")
    return flight


class Status(enum.IntEnum):
    """Why a path ended (one code per path, as written by the tracer kernel)."""

    reached = 0
    collided = 1
    max_steps = 2
    stalled = 3
    out_of_bounds = 4
    non_finite = 5


MESSAGES = {
    Status.reached: "reached the goal",
    Status.collided: "the flow enters the safety shell of obstacle {info} and no shorter step stays outside",
    Status.max_steps: "the step cap ({max_steps}) ran out before the goal",
    Status.stalled: "stalled: less than {progress:.3g} m closer to the goal over {window} steps (a local-minimum trap)",
    Status.out_of_bounds: "the next point would leave the scene bounds",
    Status.non_finite: "the field or the step gave a non-finite value",
}


@dataclass(frozen=True)
class Path:
    """One planned path: points (n, 3) m, times (n,) s, status and metrics.

    length (m); iterations: accepted steps; min_clearance: least distance to any safety
    shell (m; inf where no obstacle was near); highest: the highest point (m);
    max_turn: largest angle between consecutive segments (rad); flight_time (s).
    """

    points: np.ndarray
    times: np.ndarray
    status: Status
    message: str
    length: float
    iterations: int
    min_clearance: float
    highest: np.ndarray
    max_turn: float
    flight_time: float
    nonconverged: int = 0
    projected: int = 0
    params: dict = field(default_factory=dict)

    @property
    def success(self) -> bool:
        return self.status == Status.reached

    def summary(self) -> dict:
        """The metrics as a flat dict (for tables, CSV and JSON)."""
        return {
            "status": self.status.name,
            "length": self.length,
            "iterations": self.iterations,
            "min_clearance": self.min_clearance,
            "highest_x": float(self.highest[0]),
            "highest_y": float(self.highest[1]),
            "highest_z": float(self.highest[2]),
            "max_turn_deg": float(np.degrees(self.max_turn)),
            "flight_time": self.flight_time,
            **self.params,
        }


@dataclass(frozen=True)
class TraceResult:
    """Many paths from one or more launches, with per-path status.

    points (S, cap, 3) m and times (S, cap) s are fixed-capacity buffers; count (S,) gives
    each path's number of points; status (S,) the codes of :class:`Status`; info (S,) the
    obstacle involved in a collision (-1 otherwise); min_clearance (S,) m: the least
    clearance over the path's points (the goal excepted), exact by the kernels' distances;
    nonconverged (S,): distance solves that did not converge (the steps' and the least
    clearance's); projected (S,): steps moved back out of a safety shell (see
    kernels/trace.py); params: one dict per path of the swept parameters (empty for plain
    traces).
    """

    points: np.ndarray
    times: np.ndarray
    count: np.ndarray
    status: np.ndarray
    info: np.ndarray
    min_clearance: np.ndarray
    nonconverged: np.ndarray
    projected: np.ndarray
    max_steps: int
    stall_window: int
    stall_progress: float
    params: tuple = ()

    def __len__(self) -> int:
        return int(self.count.shape[0])

    @property
    def success(self) -> np.ndarray:
        return self.status == Status.reached

    def message(self, i: int) -> str:
        """Path i's status in words (which obstacle it hit, how far it got, ...)."""
        i = self._index(i)
        st = Status(int(self.status[i]))
        text = MESSAGES[st].format(
            info=int(self.info[i]) + 1, max_steps=self.max_steps, window=self.stall_window, progress=self.stall_progress
        )
        clear = float(self.min_clearance[i])
        if clear < 0.0:
            # a seed inside a shell (the path ends collided at once), or a point the steps'
            # solves let through that the least-clearance passes' exact solves caught
            text += f"; a point lies {-clear:.3g} m inside an obstacle's safety shell (least clearance {clear:.3g} m)"
        return text

    def _index(self, i) -> int:
        n = len(self.status)
        if not is_integer(i, -n, n - 1):
            raise IndexError(f"path index must be an integer in [{-n}, {n - 1}] ({n} paths), got {i!r}")
        return int(i) % n

    def lengths(self) -> np.ndarray:
        """Path lengths (S,) m, vectorised over the buffer."""
        seg = np.linalg.norm(np.diff(self.points, axis=1), axis=2)
        valid = np.arange(seg.shape[1])[None, :] < (self.count[:, None] - 1)
        return np.where(valid, seg, 0.0).sum(axis=1)

    def path(self, i: int) -> Path:
        """Path i as a :class:`Path` with its metrics."""
        i = self._index(i)
        n = int(self.count[i])
        pts = self.points[i, :n].astype(np.float64)
        seg = np.diff(pts, axis=0)
        seglen = np.linalg.norm(seg, axis=1)
        turn = 0.0
        if len(seg) >= 2:
            a, b = seg[:-1], seg[1:]
            la, lb = seglen[:-1], seglen[1:]
            ok = (la > 1e-9) & (lb > 1e-9)
            if ok.any():
                cos = np.sum(a[ok] * b[ok], axis=1) / (la[ok] * lb[ok])
                turn = float(np.max(np.arccos(np.clip(cos, -1.0, 1.0))))
        top = pts[int(np.argmax(pts[:, 2]))]
        clear = float(self.min_clearance[i])
        return Path(
            points=pts,
            times=self.times[i, :n].astype(np.float64),
            status=Status(int(self.status[i])),
            message=self.message(i),
            length=float(seglen.sum()),
            iterations=max(n - 1, 0),
            min_clearance=clear if clear < 1e29 else float("inf"),
            highest=top,
            max_turn=turn,
            flight_time=float(self.times[i, n - 1]),
            nonconverged=int(self.nonconverged[i]),
            projected=int(self.projected[i]),
            params=dict(self.params[i]) if self.params else {},
        )

    def paths(self) -> list[Path]:
        """Every path as a Path (points m, times s, status, metrics)."""
        return [self.path(i) for i in range(len(self))]

    def status_counts(self) -> dict:
        """How many paths ended with each status, by name (every status, zeros included)."""
        return {s.name: int((self.status == s).sum()) for s in Status}


def _planner_of(scene: Scene, planner: Planner | None, overrides: dict) -> Planner:
    check_scene(scene)
    if planner is not None and not isinstance(planner, Planner):
        raise TypeError(f"planner must be an afm.Planner or None, got {type(planner).__name__}")
    pl = planner or scene.planner
    uav = " (speed and safety_radius are UAV fields: scene.replace(uav={...}))"
    known_fields("plan", "planner override", overrides, Planner, {"speed": uav, "safety_radius": uav})
    pl = dataclasses.replace(pl, **overrides) if overrides else pl
    if pl.goal_tolerance != scene.planner.goal_tolerance:
        scene.check_reach(pl.goal_tolerance)  # the last jump to the goal must stay clear
    return pl


def _check_positive_or_none(value, name: str) -> None:
    """StepPairs option ``name``, checked: a positive int or None."""
    if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value < 1):
        raise ValueError(f"StepPairs.{name} must be a positive int or None, got {value!r}")


def _mixed_offsets(plan: list, seeds: int) -> np.ndarray:
    """Where each kind's part of StepPairs.mixed begins: its rows × seeds after the kinds before it."""
    return np.cumsum([0] + [int(solved.shape[0]) * seeds for _, solved, _ in plan[:-1]]).astype(np.int32)


@dataclass
class StepPairs:
    """A batch's plan and buffers for stepping "afm" in passes over pairs
    (kernels/trace_pairs.py): one solve launch per kind of obstacle, one per kind for the
    pairs in cells of mixed answers (``lean``, default on CUDA; False: those go to closest_any
    too, as on the CPU, where each launch costs more than its work), the listed pairs'
    closest_any, the combination per path; ``block``: threads per block of these launches
    (PAIR_BLOCK on CUDA; None: Warp's default); ``registers``, ``combine_registers``: at most
    so many registers per thread in the step_pairs launches (an int: every kind's; a dict: per
    kind, kernels/pairs.py KIND_REVOLUTION, KIND_GENERAL) and in the combination on CUDA
    (PAIR_REGISTERS, COMBINE_REGISTERS; None: the compiler's choice); ``listed_threads``:
    threads of the launches over listed pairs (mixed cells, closest_any and the fused steps
    after the combination) on CUDA, at most the lists' room (None: LISTED_THREADS_PER_SM per
    multiprocessor). Set them before the first launch (a GPU replays the graph it captured
    then). closest_any's lists (step_pairs', the lean solves') are two per parity of the round
    (kernels/trace_pairs.py)."""

    solve: list  # (kind, obstacle rows, their pair rows): afm.field.pair_slots
    pair_obstacle: wp.array  # pair row -> obstacle
    combine_key: tuple  # (obstacles, sphere mask) of the scene's step_combine_kernel
    terms: wp.array  # (pair rows, paths) vec4: (P v_T, η)
    near: wp.array  # (pair rows, paths) vec4: the closest point's outward normal and the signed distance (m)
    rest: wp.array  # (4, rows * paths): listed pairs (r * paths + i) for closest_any: rest_list
    counts: wp.array  # (MIXED_COUNTS + kinds,): rest's entries per row, then each kind's in mixed (cleared by the combination)
    mixed: wp.array  # listed pairs in cells of mixed answers, a part of (its rows × paths) per kind
    bad: wp.array  # (paths,): solves of the step that did not converge
    lean: bool
    block: int | None
    registers: int | dict | None = None
    combine_registers: int | None = None
    mixed_first: wp.array | None = None  # (kinds,): where each kind's part of ``mixed`` begins
    last_counts: wp.array | None = None  # (1 + kinds,): the last round's closest_any entries and mixed ones per kind
    listed_threads: int | None = None

    @classmethod
    def build(cls, rows: np.ndarray, seeds: int, device: str) -> StepPairs:
        plan, obstacle, spheres = pair_slots(rows, device)
        r = max(obstacle.shape[0], 1)
        cuda = wp.get_device(device).is_cuda

        def pair_list(*lists):
            return wp.empty((*lists, r * seeds), dtype=wp.int32, device=device)

        _ktp.step_combine_kernel(len(rows), spheres)  # checks the scene's counts
        first = _mixed_offsets(plan, seeds)
        return cls(plan, obstacle, (len(rows), spheres),
                   wp.empty((r, seeds), dtype=wp.vec4, device=device), wp.empty((r, seeds), dtype=wp.vec4, device=device),
                   pair_list(4), wp.zeros(_ktp.MIXED_COUNTS + len(plan), dtype=wp.int32, device=device), pair_list(),
                   wp.zeros(seeds, dtype=wp.int32, device=device), cuda, PAIR_BLOCK if cuda else None,
                   dict(PAIR_REGISTERS) if cuda else None, COMBINE_REGISTERS if cuda else None,
                   wp.array(first, dtype=wp.int32, device=device), wp.zeros(1 + len(plan), dtype=wp.int32, device=device))

    def check(self) -> None:
        """One clear error for an option that is not a positive int or None (``registers``
        per kind), before any launch."""
        caps = [self.registers]
        if isinstance(self.registers, dict):
            unknown = set(self.registers) - {KIND_REVOLUTION, KIND_GENERAL}
            if unknown:
                raise ValueError(f"StepPairs.registers: kinds must be KIND_REVOLUTION ({KIND_REVOLUTION}) or "
                                 f"KIND_GENERAL ({KIND_GENERAL}) of kernels/pairs.py, got {sorted(unknown, key=repr)}")
            caps = list(self.registers.values())
        for name, values in (("listed_threads", [self.listed_threads]), ("registers", caps),
                             ("combine_registers", [self.combine_registers])):
            for v in values:
                _check_positive_or_none(v, name)

    @property
    def combine(self):
        """The scene's step_combine_kernel, with ``combine_registers``."""
        return _ktp.step_combine_kernel(*self.combine_key, self.combine_registers)

    def solve_kernel(self, kind: int):
        """Kind ``kind``'s step_pairs_kernel, with its ``registers`` (check() checks them)."""
        cap = self.registers.get(kind) if isinstance(self.registers, dict) else self.registers
        return _ktp.step_pairs_kernel(kind, cap)

    def rest_list(self, parity: int, lean: bool = False) -> tuple:
        """(list, count) of closest_any's pairs in rounds of this parity, those step_pairs lists
        or (``lean``) those the lean solves list."""
        j = 2 * parity + int(lean)
        return self.rest[j], self.counts[j:j + 1]

    def mixed_counts(self) -> np.ndarray:
        """Each kind's pairs in cells of mixed answers so far in this round (a read from the
        device; the combination clears them)."""
        return self.counts.numpy()[_ktp.MIXED_COUNTS:]

    def lists(self, q: int, parity: int) -> tuple:
        """(list, count) where step_pairs puts kind q's pairs of mixed cells in rounds of this
        parity: its part of ``mixed`` where ``lean``, else closest_any's list."""
        if not self.lean:
            return self.rest_list(parity)
        first = int(_mixed_offsets(self.solve, self.terms.shape[1])[q])
        c = _ktp.MIXED_COUNTS + q
        return self.mixed[first:first + int(self.solve[q][1].shape[0]) * self.terms.shape[1]], self.counts[c:c + 1]

    @property
    def lean_kernel(self):
        """step_lean_pairs_kernel of the plan's kinds."""
        return _ktp.step_lean_pairs_kernel(tuple(kind for kind, _, _ in self.solve))

    def kernels(self) -> list:
        lean = [self.lean_kernel] if self.lean else []
        mark = [] if self.lean else [_ktp.step_mark_pairs]
        return [self.solve_kernel(kind) for kind, _, _ in self.solve] + lean + mark + [self.combine, _ktp.step_tail_pairs]


@dataclass
class TraceLaunch:
    """A batch's device buffers, ready to launch (again): :func:`prepare_batch`."""

    inputs: list
    outputs: dict
    seeds: int
    device: str
    max_steps: int
    stall_window: int
    stall_progress: float
    params: tuple
    kernel: object = None  # the fused tracer compiled for this batch's integrator
    stepped: bool = False  # one step of every path per round of launches (Euler; kernels/trace.py)
    light: object = None  # the stepped tracer's step_light for this scene (kernels/trace.py step_light_kernel)
    table: object = None  # its obstacle table (kernels/field.py obstacle_table)
    start_info: StartInfo | None = None  # the "afm" start tables (last input), where built
    light_steps: int = LIGHT_STEPS  # steps per path and step_light launch (on a GPU read once, into the graph)
    pairs: StepPairs | None = None  # the stepped "afm" tracer's passes over pairs, where they apply
    threads: int | None = None  # concurrent launches of the one-launch tracer on the CPU (None: cpu_threads())
    graph: bool = True  # stepped, on a GPU: replay one captured graph of STEP_CHUNK rounds (False: launch by launch)
    order: np.ndarray | None = None  # the seed of each path slot on the device (prepare_batch ``order``); None: slot i is seed i
    _store: object = None
    _graph: object = None
    _low: object = None  # least_clearance's lower bounds on every CLEARANCE_REFINE-th point
    _items: object = None  # its list of distance solves
    _item_count: object = None

    def launch(self) -> None:
        """Trace every path on the device buffers (no transfers; the stepped tracer reads back
        one count of live paths per STEP_CHUNK rounds)."""
        if not self.seeds:
            return
        if self.stepped:
            self._launch_stepped()
        else:
            self._launch_fused()
        self.least_clearance()

    def _launch_fused(self) -> None:
        """The one-launch tracer; on the CPU the paths split over ``threads`` concurrent
        launches (None: afm.device.cpu_threads()), each on its seeds' rows of the per-path buffers."""
        s, dev = self.seeds, self.device
        threads = 1 if dev != "cpu" else max(1, min(int(self.threads or cpu_threads()), s))
        outputs = list(self.outputs.values())

        def run(a: int, b: int, t: int) -> None:
            whole = a == 0 and b == s
            inputs = [x[a:b] if j in PER_PATH_INPUTS and x.shape[0] == s and not whole else x
                      for j, x in enumerate(self.inputs)]
            wp.launch(self.kernel, dim=b - a, inputs=inputs, outputs=outputs if whole else [x[a:b] for x in outputs],
                      device=dev)

        run_parts(s, threads, run)

    def _seed_rows(self, a: np.ndarray) -> np.ndarray:
        """A device output's rows (one per path slot) as a C-contiguous array in the seeds'
        order (``order``)."""
        if self.order is None:
            return np.ascontiguousarray(a)
        out = np.empty(a.shape, dtype=a.dtype)
        out[self.order] = a
        return out

    def least_clearance(self) -> None:
        """The least clearance along each "ifds" path, whose steps solved distances only near a
        shell, and each culled "afm" one, whose steps solved the left-out obstacles only near a shell (launch
        runs it): kernels/trace.py clearance_first over every CLEARANCE_STRIDE-th
        point, then finer passes (clearance_mark lists the solves that each point's bounds
        leave, clearance_solve runs them), down to every point. One read of the list's length
        per pass."""
        _, rows, k, mesh_ids, mesh_rows, m, prms, vos, _, _, warm, _ = self.inputs
        o, s, dev = self.outputs, self.seeds, self.device
        cap = o["path"].shape[1]
        refine = _kt.CLEARANCE_REFINE
        if self._low is None:
            self._low = wp.empty((s, cap // refine + 1), dtype=float, device=dev)
            self._items = wp.empty(max(s, 1) * CLEARANCE_ITEMS, dtype=wp.vec3i, device=dev)
            self._item_count = wp.zeros(1, dtype=wp.int32, device=dev)
        low, count = self._low, self._item_count
        wp.launch(_kt.clearance_start, dim=s, inputs=[prms, vos, k, o["clear"]], device=dev)
        wp.launch(_kt.clearance_first, dim=s, inputs=[rows, k, mesh_ids, mesh_rows, m, prms, vos, warm, o["path"], o["n"],
                                                     o["status"], low, o["clear"], o["bad"]], device=dev)

        def mark(stride: int) -> int:
            count.zero_()
            wp.launch(_kt.clearance_mark, dim=(s, (cap - 1) // stride + 1),
                      inputs=[rows, k, mesh_ids, mesh_rows, m, prms, vos, o["path"], o["n"], o["status"], stride, low,
                              o["clear"], self._items, count], device=dev)
            return int(count.numpy()[0])

        stride = _kt.CLEARANCE_STRIDE // refine
        while stride >= 1:
            listed = mark(stride)
            if listed > self._items.shape[0]:  # more than the list holds: again, with room
                self._items = wp.empty(2 * listed, dtype=wp.vec3i, device=dev)
                mark(stride)
            if listed:
                threads = min(listed, self.heavy_threads())
                wp.launch(_kt.clearance_solve, dim=threads,
                          inputs=[rows, prms, vos, warm, o["path"], self._items, count, threads, low, o["clear"],
                                  o["bad"]], device=dev)
            stride //= refine

    def _stepped_buffers(self):
        if self._store is None:
            s, dev, o = self.seeds, self.device, self.outputs
            st = _kt.TraceStore()
            for name in ("path", "times", "n", "status", "info", "clear", "bad", "projected"):
                setattr(st, name, o[name])
            st.x = wp.empty(s, dtype=wp.vec3, device=dev)
            st.v0 = wp.empty(s, dtype=wp.vec3, device=dev)
            st.t = wp.empty(s, dtype=float, device=dev)
            st.window_start = wp.empty(s, dtype=float, device=dev)
            st.step = wp.empty(s, dtype=wp.int32, device=dev)
            st.live = wp.empty(s, dtype=wp.int32, device=dev)
            st.handed = wp.zeros(s, dtype=wp.int32, device=dev)
            st.first_v = wp.empty(s, dtype=wp.vec3, device=dev)
            st.first_clear = wp.empty(s, dtype=float, device=dev)
            st.first_nearest = wp.empty(s, dtype=wp.int32, device=dev)
            st.first_normal = wp.empty(s, dtype=wp.vec3, device=dev)
            st.first_sdist = wp.empty(s, dtype=float, device=dev)
            st.first_bad = wp.empty(s, dtype=wp.int32, device=dev)
            self._store = (st, wp.empty((2, s), dtype=wp.int32, device=dev), wp.zeros(3, dtype=wp.int32, device=dev))
        return self._store

    def heavy_threads(self) -> int:
        """Threads of each step_clear and step_full launch: one per path on the CPU, at most
        HEAVY_THREADS_PER_SM per multiprocessor on a GPU."""
        d = wp.get_device(self.device)
        if not d.is_cuda:
            return self.seeds
        return max(1, min(self.seeds, d.sm_count * HEAVY_THREADS_PER_SM))

    def _launch_stepped(self, after_step=None) -> None:
        """The stepped tracer; ``after_step()`` (not while graphed) runs after each step's launches."""
        cuda = wp.get_device(self.device).is_cuda
        graphed = cuda and self.graph
        if graphed and after_step is not None:
            raise ValueError("after_step needs graph = False: a graph cannot run host code")
        rest_threads = 1  # threads of the launches over listed pairs (a CPU launch takes one)
        if self.pairs is not None:
            self.pairs.check()
            want = self.pairs.listed_threads
            if STEP_CHUNK % 2:
                raise ValueError(f"STEP_CHUNK must be even for StepPairs (its lists alternate by round), got {STEP_CHUNK}")
            if cuda:
                per_sm = wp.get_device(self.device).sm_count * LISTED_THREADS_PER_SM
                rest_threads = min(want or per_sm, self.pairs.rest.shape[1])
        seeds, rows, k, mesh_ids, mesh_rows, m, prms, vos, tp, terms, warm, tabs = self.inputs
        store, lists, counts = self._stepped_buffers()
        s, dev = self.seeds, self.device
        heavy = self.heavy_threads()
        if self.pairs is not None:
            self.pairs.counts.zero_()  # zero after every whole step; this, after a step cut short
        wp.launch(_kt.step_begin, dim=s, inputs=[seeds, rows, k, mesh_ids, mesh_rows, m, prms, vos, tp, terms, warm, tabs, store],
                  device=dev)

        # "ifds": on a GPU step_clear and step_full run only where their lists are not empty
        # (a conditional graph node on the count; drivers before CUDA 12.4 have none: the
        # kernels launch every round)
        conditional = graphed and wp.is_conditional_graph_supported()
        handed = (counts[_kt.LIST_CLEAR:_kt.LIST_CLEAR + 1], counts[_kt.LIST_FULL:_kt.LIST_FULL + 1])

        def heavy_step(kern) -> None:
            wp.launch(kern, dim=heavy, inputs=[rows, k, mesh_ids, mesh_rows, m, prms, vos, tp, terms, warm, tabs, store,
                                               lists, counts, heavy], device=dev)

        pp = self.pairs
        block = pp.block if pp is not None else None

        def pair_launch(kern, dim: int, inputs: list) -> None:
            wp.launch(kern, dim=dim, inputs=inputs, device=dev, block_dim=block)

        # each parity's lists (StepPairs.lists, rest_list), made once
        mixed_lists = [[pp.lists(q, p) for q in range(len(pp.solve))] for p in (0, 1)] if pp is not None else []
        rest_lists = [(pp.rest_list(p), pp.rest_list(p, True)) for p in (0, 1)] if pp is not None else []

        def pair_step(parity: int) -> None:
            # the end points' solves per kind, the pairs in mixed cells, the combination, then
            # closest_any and the fused steps (kernels/trace_pairs.py); no memset nodes: the
            # solve launches clear the round before's hand-off counts, the combination the
            # pairs' lists (zero when allocated)
            tag = _kt.WAIT + parity
            listed, rest = rest_lists[parity]
            for q, (kind, solved, pair_rows) in enumerate(pp.solve):
                pair_launch(pp.solve_kernel(kind), (solved.shape[0], s),
                            [rows, prms, vos, tp, warm, tabs, store, solved, pair_rows, pp.terms, pp.near,
                             *mixed_lists[parity][q], *listed, counts])
            if pp.lean:
                # every kind's in one launch: these lists are seldom empty; it also marks the
                # paths of ``listed`` as waiting
                pair_launch(pp.lean_kernel, rest_threads, [rows, prms, vos, tp, warm, tabs, store, pp.pair_obstacle,
                                                           pp.mixed, pp.mixed_first, pp.counts, rest_threads, pp.terms,
                                                           pp.near, *rest, *listed, tag])
            else:
                pair_launch(_ktp.step_mark_pairs, rest_threads, [store, *listed, s, rest_threads, tag])
            pair_launch(pp.combine, s, [self.table, prms, vos, tp, store, pp.terms, pp.near, pp.bad, lists, counts,
                                        pp.counts, pp.last_counts, tag])
            pair_launch(_ktp.step_tail_pairs, rest_threads,
                        [rows, k, mesh_ids, mesh_rows, m, prms, vos, tp, terms, warm, tabs, store, pp.pair_obstacle,
                         *listed, *rest, rest_threads, pp.terms, pp.near, pp.bad, lists, counts])

        def chunk() -> None:
            for j in range(STEP_CHUNK):
                if pp is not None:
                    pair_step(j % 2)
                else:
                    counts.zero_()
                    wp.launch(self.light, dim=s, inputs=[rows, self.table, k, m, prms, vos, tp, warm, store, lists,
                                                         counts, self.light_steps], device=dev, block_dim=STEP_BLOCK)
                    for kern, count in zip((_kt.step_clear, _kt.step_full), handed):
                        if conditional:
                            wp.capture_if(count, on_true=lambda kern=kern: heavy_step(kern))
                        else:
                            heavy_step(kern)
                if after_step is not None:
                    after_step()
            counts.zero_()
            wp.launch(_kt.count_live, dim=s, inputs=[store, tp, counts], device=dev)

        if graphed and self._graph is None:
            # one graph of STEP_CHUNK rounds, replayed: the host only launches it and reads a count
            # the variant each launch uses (Warp builds a module per block size)
            loads = [(kern, block) for kern in pp.kernels()] if pp else [(self.light, STEP_BLOCK), (_kt.step_clear, None)]
            for kern, kb in (*loads, (_kt.step_full, None), (_kt.count_live, None)):
                wp.load_module(kern.module, device=dev, block_dim=kb)
            with wp.ScopedCapture(device=dev) as cap:
                chunk()
            self._graph = cap.graph

        # launches of STEP_CHUNK rounds while paths have steps left: a path takes at most two
        # rounds per step (StepPairs: one where it waits for closest_any)
        for _ in range(0, 2 * self.max_steps, STEP_CHUNK):
            if graphed:
                wp.capture_launch(self._graph)
            else:
                chunk()
            if int(counts.numpy()[2]) == 0:
                break

    def result(self) -> TraceResult:
        """Copy the paths back to the host, in the seeds' order."""
        host = {key: self._seed_rows(a.numpy()) for key, a in self.outputs.items()}
        return TraceResult(
            points=host["path"],
            times=host["times"],
            count=host["n"],
            status=host["status"],
            info=host["info"],
            min_clearance=host["clear"],
            nonconverged=host["bad"],
            projected=host["projected"],
            max_steps=self.max_steps,
            stall_window=self.stall_window,
            stall_progress=self.stall_progress,
            params=self.params,
        )


def seed_order(points: np.ndarray, bounds, device: str, bits: int = SORT_BITS) -> np.ndarray:
    """The permutation of ``points`` (n, 3) m that sorts them by Morton key (``bits`` per axis)
    over the box ``bounds`` (lo, hi) m, ties in their order (kernels/order.py, on ``device``)."""
    n = points.shape[0]
    keys, order = (wp.empty(2 * n, dtype=wp.int32, device=device) for _ in range(2))
    morton_sort(wp.array(points.astype(np.float32), dtype=wp.vec3, device=device), n, morton_grid(bounds, bits), bits,
                keys, order, device)
    return order.numpy()[:n].copy()


def prepare_batch(
    scene: Scene,
    seeds,
    variants: list[tuple[Planner, float]],
    variant_of_seed,
    *,
    integrator: str,
    step: float,
    max_steps: int,
    goal_tolerance: float,
    device: str | None = None,
    params: tuple = (),
    projection: bool = True,
    stepped: bool | None = None,
    starts: bool | str = "auto",
    pairs: bool | None = None,
    threads: int | None = None,
    step_major: bool | None = None,
    order: bool | None = None,
) -> TraceLaunch:
    """Check the inputs and upload them: the device side of :func:`trace_batch`.

    ``stepped``: trace one step of every path per round of launches (Euler only; the same
    paths as the one-launch tracer, faster on a GPU: kernels/trace.py); None: on CUDA
    devices for Euler. ``starts``: start tables for the "afm" distance solves (afm/starts.py,
    over the scene's bounds, where the tracer stops paths; ellipsoids start from the last
    step's answer where there is one; the tables serve every variant of the batch); True,
    False, nodes per axis, or "auto": where seeds × max_steps is at least START_AUTO_POINTS and
    the tables take at most START_MAX_BYTES; True and "auto" take START_NODES per axis, or
    STEP_START_NODES where the tracing is stepped on CUDA, seeds × max_steps is at least
    STEP_START_POINTS and those fit (fewer pairs in cells of mixed answers, for a longer
    build: afm/starts.py). ``pairs``: step "afm" in passes over pairs
    (kernels/trace_pairs.py: the solves one thread per (obstacle, path)) where the tracing is
    stepped, every variant is "afm" without culling, the scene has 1..UNROLL_MAX_TERMS
    superquadrics and no meshes, and start tables are built; None: wherever that holds,
    True: there too (ValueError where it does not), False: never. ``threads``: concurrent
    launches of the one-launch tracer on the CPU, each over a part of the paths (None:
    afm.device.cpu_threads(), one per core unless AFM_CPU_THREADS says otherwise; the paths
    do not depend on it). ``step_major``: the paths' points and times held step-major on the
    device (point n of every path side by side, each path a strided row: a stepped step's
    stores fill whole cache lines instead of touching a line per path); the same results;
    None: where "afm" is stepped on CUDA (faster there: benchmarks/README.md). ``order``: the
    paths in the order of their seeds' Morton keys over the scene's bounds on the device
    (neighbouring paths in neighbouring threads: their solves take the same branches and read
    the same cells of the start tables); the same results, in the seeds' order; None: as
    ``step_major`` (measured there)."""
    init()
    check_scene(scene)
    if pairs is not None and not isinstance(pairs, (bool, np.bool_)):
        raise ValueError(f"pairs={pairs!r}; expected True, False or None")
    if threads is not None and not is_integer(threads, 1):
        raise ValueError(f"threads={threads!r}; expected None or an integer >= 1")
    for name, value in (("step_major", step_major), ("order", order)):
        if value is not None and not isinstance(value, (bool, np.bool_)):
            raise ValueError(f"{name}={value!r}; expected True, False or None")
    if not is_integer(max_steps, 1, MAX_STEPS):
        raise ValueError(f"max_steps={max_steps!r}; expected an integer in [1, {MAX_STEPS}]")
    if not isinstance(variants, (list, tuple)) or not variants:
        raise ValueError(f"variants must be a non-empty list of (Planner, safety radius (m)), got {variants!r}")
    for i, v in enumerate(variants):
        if not (isinstance(v, (list, tuple)) and len(v) == 2 and isinstance(v[0], Planner)):
            raise TypeError(f"variants[{i}] must be a pair (Planner, safety radius (m)), got {v!r}")
        UAV(scene.uav.speed, v[1])  # SceneError unless the radius is a positive finite number
    if not is_real(step):
        raise ValueError(f"step={step!r}; expected a number (s)")
    # every variant's shells leave the goal's reach ball clear (Scene checks its own D0's;
    # the largest radius decides)
    d0 = max(float(v[1]) for v in variants)
    if d0 != scene.uav.safety_radius or goal_tolerance != scene.planner.goal_tolerance:
        try:
            scene.check_reach(goal_tolerance, d0)
        except SceneError as err:
            if d0 == scene.uav.safety_radius:
                raise
            raise SceneError(err.where, f"{err.field} (with a variant's safety_radius {d0:g} m)", err.value,
                             err.expected) from None
    speed = scene.uav.speed
    flight = check_flight(speed, step)
    dev = resolve_device(device)
    pts = check_points(seeds, "seeds")
    s = pts.shape[0]
    if integrator not in INTEGRATORS:
        raise ValueError(f"unknown integrator {integrator!r}; valid: {', '.join(INTEGRATORS)}")
    nodes = start_nodes(starts)
    cuda = wp.get_device(dev).is_cuda
    if stepped is None:
        stepped = integrator == "euler" and cuda
    elif stepped and integrator != "euler":
        raise ValueError(f"stepped tracing is for integrator 'euler', got {integrator!r}")
    # step-major and ordered where measured: "afm" stepped on CUDA ("ifds" takes several steps
    # of a path per launch)
    stepped_afm = bool(stepped and cuda and all(pl.formulation == "afm" for pl, _ in variants))
    step_major = stepped_afm if step_major is None else step_major
    order = stepped_afm if order is None else order
    if (stepped and cuda and isinstance(starts, (bool, str)) and s * int(max_steps) >= STEP_START_POINTS
            and table_bytes(scene.obstacle_rows, STEP_START_NODES) <= START_MAX_BYTES):
        nodes = STEP_START_NODES  # finer tables: fewer pairs in cells of mixed answers
    vos = np.asarray(variant_of_seed, dtype=np.int32)
    if vos.shape != (s,) or (s and (vos.min() < 0 or vos.max() >= len(variants))):
        raise ValueError(f"variant_of_seed must be {s} indices into {len(variants)} variants, got shape {vos.shape}")
    perm = seed_order(pts, scene.bounds, dev) if order and s else None
    if perm is not None:
        pts, vos = pts[perm], vos[perm]
    prms = []
    for pl, d0 in variants:
        p = field_params(scene, pl)
        p.d0 = float(d0)
        prms.append(p)
    rows = scene.obstacle_rows.astype(np.float32)
    k = rows.shape[0]
    mesh_ids, mesh_rows, m = mesh_arrays(scene.meshes, dev)
    cap = max_steps + 2
    tp = _kt.TraceParams()
    tp.dt = float(step)
    tp.max_steps = int(max_steps)
    tp.goal_tolerance = float(goal_tolerance)
    tp.lo = wp.vec3(*scene.bounds[0])
    tp.hi = wp.vec3(*scene.bounds[1])
    window = max(5, int(round(STALL_WINDOW_LENGTH / flight)))
    progress = STALL_FRACTION * window * flight
    tp.stall_window = window
    tp.stall_progress = float(progress)
    tp.projection = 1 if projection else 0
    # the paths' points and times (float32)
    require_memory(s * cap * 16, dev, f"{s} paths of up to {cap} points need", "fewer seeds or a smaller max_steps")

    def per_point(dtype) -> wp.array:
        # (paths, points); step-major: a transposed view of (points, paths)
        if step_major:
            return wp.zeros((cap, s), dtype=dtype, device=dev).transpose()
        return wp.zeros((s, cap), dtype=dtype, device=dev)

    out = dict(
        path=per_point(wp.vec3),
        times=per_point(float),
        n=wp.empty(s, dtype=wp.int32, device=dev),
        status=wp.empty(s, dtype=wp.int32, device=dev),
        info=wp.empty(s, dtype=wp.int32, device=dev),
        clear=wp.empty(s, dtype=float, device=dev),
        bad=wp.empty(s, dtype=wp.int32, device=dev),
        projected=wp.empty(s, dtype=wp.int32, device=dev),
    )
    rows_dev = obstacle_array(rows, dev)
    tabs, info = no_start_table(dev), None
    if starts is not False and k > 0 and any(pl.formulation == "afm" for pl, _ in variants):
        fits = table_bytes(scene.obstacle_rows, nodes) <= START_MAX_BYTES
        if not isinstance(starts, str) or (fits and s * int(max_steps) >= START_AUTO_POINTS):
            tabs, info = build_start_table(scene.obstacle_rows, rows_dev, scene.bounds, dev, nodes)
    inputs = [
        wp.array(pts.astype(np.float32), dtype=wp.vec3, device=dev),
        rows_dev,
        k,
        mesh_ids,
        mesh_rows,
        m,
        wp.array(prms, dtype=FieldParams, device=dev),
        wp.array(vos, dtype=wp.int32, device=dev),
        tp,
        *scratch_buffers(s, k, m, [pl.nearest for pl, _ in variants], dev),
        tabs,
    ]
    light = _kt.step_light_kernel(k, ellipsoid_mask(rows)) if m == 0 else _kt.step_light
    why = None  # why the passes over pairs do not apply
    if not stepped:
        why = "the tracing is not stepped"
    elif any(pl.formulation != "afm" or 0 < pl.nearest < k for pl, _ in variants):
        why = 'a variant is not "afm" or culls obstacles'
    elif m or not 1 <= k <= UNROLL_MAX_TERMS:
        why = f"the scene has {k} superquadrics and {m} meshes (expected 1..{UNROLL_MAX_TERMS} and none)"
    elif info is None:
        why = "no start tables are built"
    elif obstacle_kinds(rows)[0].all():
        why = "every obstacle is a sphere (no distance solve for passes over pairs to make)"
    if pairs and why:
        raise ValueError(f"pairs=True, but {why}")
    job = TraceLaunch(inputs, out, s, dev, max_steps, window, progress, tuple(params),
                      _kt.trace_kernel(INTEGRATORS.index(integrator)), bool(stepped), light, obstacle_table(rows), info)
    if pairs is not False and why is None and s:
        job.pairs = StepPairs.build(rows, s, dev)
    job.threads = None if threads is None else int(threads)
    job.order = perm
    return job


def trace_batch(scene: Scene, seeds, variants: list[tuple[Planner, float]], variant_of_seed, **kw) -> TraceResult:
    """One launch: seed i traced with field variant ``variants[variant_of_seed[i]]``.

    A variant is (planner, safety_radius D0 in m); the integrator, step Δt (s), step cap and
    goal tolerance (m) are shared by the launch (keywords of :func:`prepare_batch`).
    """
    job = prepare_batch(scene, seeds, variants, variant_of_seed, **kw)
    job.launch()
    return job.result()


def trace(
    scene: Scene,
    seeds,
    *,
    device: str | None = None,
    planner: Planner | None = None,
    starts: bool | str = "auto",
    threads: int | None = None,
    **overrides,
) -> TraceResult:
    """Trace the streamline from each seed (S, 3) m toward the scene's goal, in one launch.

    ``overrides`` replace planner fields (formulation, step, integrator, lambda0, ...);
    ``starts``: the "afm" start tables, ``threads``: CPU launches (:func:`prepare_batch`).
    """
    pl = _planner_of(scene, planner, overrides)
    return trace_batch(
        scene,
        seeds,
        [(pl, scene.uav.safety_radius)],
        np.zeros(len(check_points(seeds, "seeds")), dtype=np.int32),
        integrator=pl.integrator,
        step=pl.step,
        max_steps=pl.max_steps,
        goal_tolerance=pl.goal_tolerance,
        device=device,
        starts=starts,
        threads=threads,
    )


def plan(scene: Scene, *, start=None, device: str | None = None, planner: Planner | None = None, **overrides) -> Path:
    """The planned path from the scene's start (or ``start`` (3,) m, checked as the scene's is)
    to its goal. ``planner`` replaces the scene's Planner; ``overrides`` replace its fields
    (formulation, step s, lambda0, theta rad, integrator, ...; as for trace)."""
    check_scene(scene)
    if start is not None:
        scene = scene.replace(start=start)  # SceneError where it is outside the bounds or not clear
    s = np.asarray(scene.start, dtype=np.float64)[None, :]
    return trace(scene, s, device=device, planner=planner, **overrides).path(0)
