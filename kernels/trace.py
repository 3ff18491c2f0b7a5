"""The batched streamline tracer: one thread per seed, the whole path in one launch ("fused"),
or one step of every path per round of launches ("stepped", for GPUs).

A path is the streamline ξ_{k+1} = ξ_k + Δξ_k of the disturbed flow v_d (the paper's
recursive integration), by explicit Euler or classical RK4. Step control: a step whose end
point lies inside a safety shell (clearance ≤ CLEARANCE_MARGIN) is, with projection on,
first moved out along the violated shell's normal to clearance 2·CLEARANCE_MARGIN (the
path slides along the shell; at creases where shells of overlapping obstacles meet, the
weighted flow points into both, and alternating projections follow the crease); failing
that, the step is halved, up to MAX_HALVINGS times; if it still ends inside, the path stops
with status COLLIDED and the last accepted point outside. Every accepted point therefore has clearance
> CLEARANCE_MARGIN (m) by the kernel's own distance, and every accepted step is no longer than
its end point's clearance + 2·D0 (step_clear_of), so that the two points' obstacle-free balls
cover it: no step passes through an obstacle's body (a 6 m step landed inside a cone and was
projected out on its far side); a longer one is halved. Between two accepted points a step may
still cut into a shell, by up to ~L²/(8R) for a step of length L along a shell of radius R. For "ifds" (whose terms need no
distance), a step solves the distance to an obstacle only where its lower bound is below
SOLVE_CAP, just enough to tell whether the point keeps the margin. The bound is the gap to
the obstacle's bounding box or ball (kernels/field.py distance_bound) or, larger near the
obstacle, D*(q) - |p - q| from the path's last solve of that obstacle at q (the signed
distance is 1-Lipschitz; kept with the warm-start entry): a path that passes an obstacle at
clearance c solves it again only once it has moved about c. The path's least clearance
over its points, over every obstacle (also for culled "afm", whose steps solve the left-out
obstacles only where their bounds come near), is found after tracing, exactly, coarse to fine (clearance_first over every
256th point, then clearance_mark and clearance_solve over every 64th, 16th, 4th and every
point): a point's floor comes from the obstacle-free balls of its neighbours in the coarser
pass (union_gap), and an obstacle is solved only where its bound is below the least found
so far. Lengths in m, times in s.

Stepped tracing (Euler only) runs, per round, three kernels over the live paths: step_light
takes up to afm.paths.LIGHT_STEPS steps (the state in registers) while the fused kernel
would solve no distance but to spheres and accept ("ifds" over at most LOCAL_TERMS
superquadrics, no culling, no meshes; the same clearance loop, spheres in closed form),
with the field kernels' lean code (unrolled over the obstacle table for up to UNROLL_TERMS
obstacles); step_clear samples the end point with its clearance, as the fused kernel does,
where step_light could not decide; step_full runs the fused kernel's whole step (halvings,
projections) for the paths whose end point lies inside a shell. The three pass paths on
through index lists (step_clear and step_full: at most afm.paths.HEAVY_THREADS_PER_SM
threads per multiprocessor, each looping over its share), so that each kernel's threads
all do its work; a GPU keeps the small register count of the common case. Same statuses
and points as fused. "afm" over a few superquadrics with start tables steps in passes over
pairs instead of step_light and step_clear (kernels/trace_pairs.py), step_full as here.
"""

import warp as wp

from .options import PLAIN, own_module

# no adjoints, no grid-stride loop (kernels/options.py). The kernels below, each its own module,
# compile with CUDA fast math as the field kernels do (approximate division, square root, exp
# and log, a few ulp): the precise forms made step_clear 39k instructions instead of 13k
wp.set_module_options(PLAIN)
KERNEL_OPTIONS = own_module()

from .geometry import STATUS_CONVERGED, closest_sphere, is_sphere, load_obstacle, obstacle_row
from .mesh import mesh_row_closest
from .starts import StartTable
from .field import CLEARANCE_NONE, closest_any, FORMULATION_IFDS, LOCAL_TERMS, FieldParams, Sample, distance_bound, ivec_terms, least_bound, local_ifds_terms, clearance_bound, slab_bound, obstacle_table, sample_field, table_ifds_terms, UNROLL_TERMS, solved_entry, target_velocity, visit, warm_empty, warm_entry, warm_usable

STATUS_REACHED = wp.constant(0)  # within goal_tolerance of the goal (the goal is appended)
STATUS_COLLIDED = wp.constant(1)  # the flow enters a safety shell and no shorter step avoids it
STATUS_MAX_STEPS = wp.constant(2)  # the step cap ran out
STATUS_STALLED = wp.constant(3)  # too little progress toward the goal over a window
STATUS_OUT_OF_BOUNDS = wp.constant(4)  # the next point would leave the scene's bounds
STATUS_NON_FINITE = wp.constant(5)  # the field or the step gave NaN or Inf

INTEGRATOR_EULER = wp.constant(0)
INTEGRATOR_RK4 = wp.constant(1)

MAX_HALVINGS = 10  # step halvings tried against a safety shell
CLEARANCE_MARGIN = 1.0e-4  # m: an accepted point keeps at least this clearance
# m: a step solves an "ifds" distance only where the obstacle's bound is below this clearance
# (enough to tell whether the end point keeps CLEARANCE_MARGIN); the least-clearance passes then
# find the path's least clearance
SOLVE_CAP = 2.0 * CLEARANCE_MARGIN
UNION_GAP_MIN_SPACING = 0.01  # union_gap: balls closer than this × the larger radius count alone
CLEARANCE_STRIDE = 256  # the least clearance's first pass visits every this-th point of a path,
CLEARANCE_REFINE = 4  # each next this many times more (256, 64, 16, 4, 1)
COLD_EVERY = 8  # every this many steps the distance solves do not start from the last answers
# (which start ellipsoids' solves otherwise): cold, or from the start tables where there are some
PROJECTIONS = 4  # shell projections tried per step (creases need alternating ones)


@wp.struct
class TraceParams:
    """Integration parameters shared by every seed."""

    dt: float  # step Δt (s)
    max_steps: int  # step cap; the buffer holds max_steps + 2 points
    goal_tolerance: float  # reach radius (m)
    lo: wp.vec3  # bounds (m)
    hi: wp.vec3
    stall_window: int  # steps per progress window
    stall_progress: float  # least approach to the goal per window (m)
    projection: int  # 1: project steps that end inside a shell back onto it; 0: only halve


@wp.func
def inside_bounds(p: wp.vec3, tp: TraceParams) -> bool:
    return p[0] >= tp.lo[0] and p[1] >= tp.lo[1] and p[2] >= tp.lo[2] and p[0] <= tp.hi[0] and p[1] <= tp.hi[1] and p[2] <= tp.hi[2]


@wp.func
def finite3(v: wp.vec3) -> bool:
    return wp.isfinite(v[0]) and wp.isfinite(v[1]) and wp.isfinite(v[2])


@wp.struct
class TraceState:
    """One path between steps (units as in TraceParams)."""

    x: wp.vec3  # last accepted point (m)
    v0: wp.vec3  # v_d there (m/s)
    t: float  # its time (s)
    n: int  # points written
    status: int  # STATUS_*; STATUS_MAX_STEPS while live
    info: int  # obstacle of a collision, else -1
    min_clear: float  # least clearance so far (m; "ifds": of the solved distances only, the least-clearance passes' after)
    window_start: float  # distance to the goal at the start of the progress window (m)
    step: int  # steps taken
    bad: int  # distance solves that did not converge
    projected: int  # steps moved back out of a shell
    live: int  # 1 while the path goes on
    handed: int  # 1: ``first`` is this step's end-point sample, already taken (stepped tracer); WAIT + 0 or 1: see WAIT
    first: Sample


@wp.struct
class TraceStore:
    """Every path's state and output buffers on the device (the stepped tracer's memory)."""

    path: wp.array2d(dtype=wp.vec3)
    times: wp.array2d(dtype=float)
    n: wp.array(dtype=wp.int32)
    status: wp.array(dtype=wp.int32)
    info: wp.array(dtype=wp.int32)
    clear: wp.array(dtype=float)
    bad: wp.array(dtype=wp.int32)
    projected: wp.array(dtype=wp.int32)
    x: wp.array(dtype=wp.vec3)
    v0: wp.array(dtype=wp.vec3)
    t: wp.array(dtype=float)
    window_start: wp.array(dtype=float)
    step: wp.array(dtype=wp.int32)
    live: wp.array(dtype=wp.int32)
    handed: wp.array(dtype=wp.int32)  # step_clear's end-point sample, for step_full
    first_v: wp.array(dtype=wp.vec3)
    first_clear: wp.array(dtype=float)
    first_nearest: wp.array(dtype=wp.int32)
    first_normal: wp.array(dtype=wp.vec3)
    first_sdist: wp.array(dtype=float)
    first_bad: wp.array(dtype=wp.int32)


@wp.func
def load_state(st: TraceStore, i: int) -> TraceState:
    s = TraceState()
    s.x = st.x[i]
    s.v0 = st.v0[i]
    s.t = st.t[i]
    s.n = st.n[i]
    s.status = st.status[i]
    s.info = st.info[i]
    s.min_clear = st.clear[i]
    s.window_start = st.window_start[i]
    s.step = st.step[i]
    s.bad = st.bad[i]
    s.projected = st.projected[i]
    s.live = st.live[i]
    s.handed = st.handed[i]
    if s.handed == 1:
        s.first.v = st.first_v[i]
        s.first.clearance = st.first_clear[i]
        s.first.nearest = st.first_nearest[i]
        s.first.normal = st.first_normal[i]
        s.first.sdist = st.first_sdist[i]
        s.first.bad = st.first_bad[i]
    return s


@wp.func
def save_first(st: TraceStore, i: int, f: Sample):
    """The end-point sample a path is handed on with."""
    st.first_v[i] = f.v
    st.first_clear[i] = f.clearance
    st.first_nearest[i] = f.nearest
    st.first_normal[i] = f.normal
    st.first_sdist[i] = f.sdist
    st.first_bad[i] = f.bad


@wp.func
def save_state(st: TraceStore, i: int, s: TraceState):
    st.x[i] = s.x
    st.v0[i] = s.v0
    st.t[i] = s.t
    st.n[i] = s.n
    st.status[i] = s.status
    st.info[i] = s.info
    st.clear[i] = s.min_clear
    st.window_start[i] = s.window_start
    st.step[i] = s.step
    st.bad[i] = s.bad
    st.projected[i] = s.projected
    st.live[i] = s.live
    st.handed[i] = s.handed
    if s.handed == 1:
        save_first(st, i, s.first)


@wp.func
def changed(a: float, b: float) -> bool:
    """a differs from b, or is 0 (whose sign a comparison does not see)."""
    return a != b or a == 0.0


@wp.func
def save_moved(st: TraceStore, i: int, s: TraceState, was: TraceState):
    """save_state after a step from ``was`` (the state as loaded): the fields every step
    changes always, the others only where they differ (fewer stores per step)."""
    st.x[i] = s.x
    st.v0[i] = s.v0
    st.t[i] = s.t
    st.n[i] = s.n
    st.step[i] = s.step
    if s.status != was.status:
        st.status[i] = s.status
    if s.info != was.info:
        st.info[i] = s.info
    if changed(s.min_clear, was.min_clear):
        st.clear[i] = s.min_clear
    if changed(s.window_start, was.window_start):
        st.window_start[i] = s.window_start
    if s.bad != was.bad:
        st.bad[i] = s.bad
    if s.projected != was.projected:
        st.projected[i] = s.projected
    if s.live != was.live:
        st.live[i] = s.live
    if s.handed != was.handed:
        st.handed[i] = s.handed
    if s.handed == 1:
        save_first(st, i, s.first)


@wp.func
def trace_begin(
    i: int,
    x: wp.vec3,
    rows: wp.array(dtype=obstacle_row),
    count: int,
    meshes: wp.array(dtype=wp.uint64),
    mesh_rows: wp.array2d(dtype=float),
    mesh_count: int,
    prm: FieldParams,
    tp: TraceParams,
    terms: wp.array2d(dtype=wp.vec4),
    warm: wp.array2d(dtype=warm_entry),
    tabs: StartTable,
    path: wp.array2d(dtype=wp.vec3),
    times: wp.array2d(dtype=float),
) -> TraceState:
    """The path's first point (the seed) and its sample; live unless the seed is out of
    bounds, inside a shell or gives a non-finite field."""
    st = TraceState()
    st.x = x
    path[i, 0] = x
    times[i, 0] = 0.0
    st.n = 1
    st.status = STATUS_MAX_STEPS
    st.info = -1
    if warm_usable(warm, i, count):
        for k in range(count):
            warm[i, k] = warm_empty()
    s = sample_field(x, rows, count, meshes, mesh_rows, mesh_count, prm, terms, i, warm, 1, 1, CLEARANCE_NONE, tabs)
    st.bad = s.bad
    st.min_clear = s.clearance
    st.v0 = s.v
    if not inside_bounds(x, tp):
        st.status = STATUS_OUT_OF_BOUNDS
    elif s.clearance <= CLEARANCE_MARGIN:
        st.status = STATUS_COLLIDED
        st.info = s.nearest
    elif not finite3(s.v):
        st.status = STATUS_NON_FINITE
    else:
        st.live = 1
        st.window_start = wp.length(x - prm.goal)
    return st


@wp.func
def reach_start(st: TraceState, i: int, prm: FieldParams, tp: TraceParams, path: wp.array2d(dtype=wp.vec3),
                times: wp.array2d(dtype=float)) -> TraceState:
    """Ends the path at the goal where a step starts within goal_tolerance of it."""
    dg = wp.length(st.x - prm.goal)
    if dg <= tp.goal_tolerance:
        st.t = st.t + dg / wp.max(wp.length(st.v0), 1.0e-12)
        st.x = prm.goal
        path[i, st.n] = st.x
        times[i, st.n] = st.t
        st.n = st.n + 1
        st.status = STATUS_REACHED
        st.live = 0
    return st


@wp.func
def step_clear_of(x: wp.vec3, xn: wp.vec3, clearance: float, d0: float) -> bool:
    """A step from x (an accepted point: its obstacle-free ball has radius > D0) to xn may be
    accepted: xn keeps the margin, and the two points' obstacle-free balls (radii D0 and
    clearance + D0, every obstacle's body outside them) cover the segment, so that no step
    passes through an obstacle (a long step could land inside one and be projected out on
    its far side)."""
    return clearance > CLEARANCE_MARGIN and wp.length(xn - x) <= clearance + 2.0 * d0


@wp.func
def finish_step(st: TraceState, xn: wp.vec3, sn: Sample, h: float, i: int, prm: FieldParams, tp: TraceParams,
                path: wp.array2d(dtype=wp.vec3), times: wp.array2d(dtype=float)) -> TraceState:
    """Take the accepted step to xn (its sample sn, step h in s): the bounds, the reach
    within the step, the new point and the progress window."""
    if not finite3(sn.v):
        st.status = STATUS_NON_FINITE
        st.live = 0
        return st
    if not inside_bounds(xn, tp):
        st.status = STATUS_OUT_OF_BOUNDS
        st.live = 0
        return st
    st.info = -1
    # reached within the step: the segment passes within goal_tolerance of the goal
    seg = xn - st.x
    ls = wp.dot(seg, seg)
    f = float(1.0)
    if ls > 0.0:
        f = wp.clamp(wp.dot(prm.goal - st.x, seg) / ls, 0.0, 1.0)
    if wp.length(st.x + seg * f - prm.goal) <= tp.goal_tolerance:
        st.t = st.t + h * f
        path[i, st.n] = prm.goal
        times[i, st.n] = st.t
        st.n = st.n + 1
        st.status = STATUS_REACHED
        st.live = 0
        return st
    st.x = xn
    st.v0 = sn.v
    st.t = st.t + h
    path[i, st.n] = xn
    times[i, st.n] = st.t
    st.n = st.n + 1
    st.min_clear = wp.min(st.min_clear, sn.clearance)
    if (st.step + 1) % tp.stall_window == 0:
        dgn = wp.length(xn - prm.goal)
        if st.window_start - dgn < tp.stall_progress:
            st.status = STATUS_STALLED
            st.live = 0
            return st
        st.window_start = dgn
    st.step = st.step + 1
    return st


@wp.func
def warm_use(step: int) -> int:
    """1: warm-start the step's distance solves from the last answers; 0 every COLD_EVERY
    steps: not (cold, or from the start tables)."""
    if (step + 1) % COLD_EVERY == 0:
        return 0
    return 1


def _make_step(rk4: bool):
    @wp.func
    def trace_step(
        st: TraceState,
        i: int,
        rows: wp.array(dtype=obstacle_row),
        count: int,
        meshes: wp.array(dtype=wp.uint64),
        mesh_rows: wp.array2d(dtype=float),
        mesh_count: int,
        prm: FieldParams,
        tp: TraceParams,
        terms: wp.array2d(dtype=wp.vec4),
        warm: wp.array2d(dtype=warm_entry),
        tabs: StartTable,
        path: wp.array2d(dtype=wp.vec3),
        times: wp.array2d(dtype=float),
    ) -> TraceState:
        """One step of a live path: the goal test, then the step with shell projections and
        halvings (module docstring), then finish_step; or the end of the path."""
        st = reach_start(st, i, prm, tp, path, times)
        if st.live == 0:
            return st
        x = st.x
        v0 = st.v0
        h = tp.dt
        accepted = int(0)
        xn = x
        sn = Sample()
        use = warm_use(st.step)
        use_end = use  # Euler: the end point's sample is the step's first
        if wp.static(rk4):
            use_end = 1  # RK4: the stages came first (k2 restarts cold)
        for j in range(MAX_HALVINGS + 1):
            if wp.static(rk4):
                # stages k2, k3, k4 at x + k·(h/2), x + k2·(h/2), x + k3·h: one call site
                ks = v0
                acc = v0
                stage = int(0)
                while stage < 3:
                    a = 0.5 * h
                    wgt = 2.0
                    if stage == 2:
                        a = h
                        wgt = 1.0
                    use_st = int(1)
                    if stage == 0:
                        use_st = use  # k2 restarts without the last answers every COLD_EVERY steps
                    ks = sample_field(x + ks * a, rows, count, meshes, mesh_rows, mesh_count, prm, terms, i, warm, use_st, 0, CLEARANCE_NONE, tabs).v
                    acc = acc + ks * wgt
                    stage = stage + 1
                xn = x + acc * (h / 6.0)
            else:
                xn = x + v0 * h
            if not finite3(xn):
                accepted = -1
                break
            # the end point, then (projection on) up to PROJECTIONS moves out along the
            # violated shell's normal to clearance 2·margin, each sampled again
            # (alternating over shells at creases): one call site
            use_q = use_end
            for m in range(PROJECTIONS + 1):
                if st.handed == 1:
                    sn = st.first  # the stepped tracer sampled this end point already (Euler, j = 0)
                    st.handed = 0
                else:
                    sn = sample_field(xn, rows, count, meshes, mesh_rows, mesh_count, prm, terms, i, warm, use_q, 1, SOLVE_CAP, tabs)
                st.bad = st.bad + sn.bad
                if sn.clearance > CLEARANCE_MARGIN:
                    if m > 0:
                        st.projected = st.projected + 1
                    break
                if tp.projection == 0 or sn.nearest < 0 or m == PROJECTIONS:
                    break
                xn = xn + sn.normal * (2.0 * CLEARANCE_MARGIN - (sn.sdist - prm.d0))
                use_q = -1
            if step_clear_of(x, xn, sn.clearance, prm.d0):
                accepted = 1
                break
            st.info = sn.nearest
            h = h * 0.5
        if accepted == -1 or not finite3(sn.v):
            st.status = STATUS_NON_FINITE
            st.live = 0
            return st
        if accepted == 0:
            st.status = STATUS_COLLIDED
            st.live = 0
            return st
        return finish_step(st, xn, sn, h, i, prm, tp, path, times)

    return trace_step


_KERNELS = {}  # integrator -> kernel


def trace_kernel(integrator: int):
    """The fused tracer compiled for one integrator (INTEGRATOR_EULER or INTEGRATOR_RK4), each
    in its own module, compiled on first use: Euler's kernel holds no RK4 stages (fewer
    inlined field evaluations, less local memory per GPU thread)."""
    if integrator not in (INTEGRATOR_EULER, INTEGRATOR_RK4):
        raise ValueError(f"integrator must be {INTEGRATOR_EULER} (Euler) or {INTEGRATOR_RK4} (RK4), got {integrator}")
    if integrator not in _KERNELS:
        _KERNELS[integrator] = _make_trace_kernel(integrator == INTEGRATOR_RK4)
    return _KERNELS[integrator]


def _make_trace_kernel(rk4: bool):
    trace_step = _make_step(rk4)

    @wp.kernel(**KERNEL_OPTIONS)
    def trace_paths(
        seeds: wp.array(dtype=wp.vec3),
        rows: wp.array(dtype=obstacle_row),
        count: int,
        meshes: wp.array(dtype=wp.uint64),
        mesh_rows: wp.array2d(dtype=float),
        mesh_count: int,
        prms: wp.array(dtype=FieldParams),
        param_of_seed: wp.array(dtype=wp.int32),
        tp: TraceParams,
        terms: wp.array2d(dtype=wp.vec4),
        warm: wp.array2d(dtype=warm_entry),
        tabs: StartTable,
        path: wp.array2d(dtype=wp.vec3),
        times: wp.array2d(dtype=float),
        n_out: wp.array(dtype=wp.int32),
        status_out: wp.array(dtype=wp.int32),
        info_out: wp.array(dtype=wp.int32),
        clearance_out: wp.array(dtype=float),
        bad_out: wp.array(dtype=wp.int32),
        projected_out: wp.array(dtype=wp.int32),
    ):
        """Trace one streamline per seed; seed i uses field parameters prms[param_of_seed[i]].

        Obstacles: the ``count`` superquadric rows, then the ``mesh_count`` meshes (index
        ``count + j``). Writes the points and their times, the point count, a status, the
        obstacle involved (COLLIDED) or -1, the least clearance along the path (m) and the
        number of distance solves that did not converge.
        """
        i = wp.tid()
        prm = prms[param_of_seed[i]]
        st = trace_begin(i, seeds[i], rows, count, meshes, mesh_rows, mesh_count, prm, tp, terms, warm, tabs, path, times)
        while st.live == 1 and st.step < tp.max_steps:
            st = wp.static(trace_step)(st, i, rows, count, meshes, mesh_rows, mesh_count, prm, tp, terms, warm, tabs, path,
                                       times)
        n_out[i] = st.n
        status_out[i] = st.status
        info_out[i] = st.info
        clearance_out[i] = st.min_clear
        bad_out[i] = st.bad
        projected_out[i] = st.projected

    return trace_paths


# ---------------------------------------------------------------------------------------
# stepped tracing (Euler): one step of every live path per round of launches

LIST_CLEAR = wp.constant(0)  # counts[0]: paths handed to step_clear
LIST_FULL = wp.constant(1)  # counts[1]: paths handed to step_full
WAIT = wp.constant(2)  # handed = WAIT + the round's parity (live 0): the path waits for closest_any (kernels/trace_pairs.py)


@wp.kernel(**KERNEL_OPTIONS)
def step_begin(
    seeds: wp.array(dtype=wp.vec3),
    rows: wp.array(dtype=obstacle_row),
    count: int,
    meshes: wp.array(dtype=wp.uint64),
    mesh_rows: wp.array2d(dtype=float),
    mesh_count: int,
    prms: wp.array(dtype=FieldParams),
    param_of_seed: wp.array(dtype=wp.int32),
    tp: TraceParams,
    terms: wp.array2d(dtype=wp.vec4),
    warm: wp.array2d(dtype=warm_entry),
    tabs: StartTable,
    store: TraceStore,
):
    """Every path's first point and state (trace_begin)."""
    i = wp.tid()
    prm = prms[param_of_seed[i]]
    st = trace_begin(i, seeds[i], rows, count, meshes, mesh_rows, mesh_count, prm, tp, terms, warm, tabs, store.path,
                     store.times)
    save_state(store, i, st)


def _make_step_light(terms: int, ellipsoids: int):
    """step_light with its field over the run-time count of rows (terms = 0) or, unrolled, over
    ``terms`` rows of the obstacle table (table_ifds_terms; the launch's count must be terms)."""
    table_terms = table_ifds_terms(terms, ellipsoids) if terms > 0 else None

    @wp.kernel(**KERNEL_OPTIONS)
    def step_light(
        rows: wp.array(dtype=obstacle_row),
        tab: obstacle_table,
        count: int,
        mesh_count: int,
        prms: wp.array(dtype=FieldParams),
        param_of_seed: wp.array(dtype=wp.int32),
        tp: TraceParams,
        warm: wp.array2d(dtype=warm_entry),
        store: TraceStore,
        lists: wp.array2d(dtype=wp.int32),
        counts: wp.array(dtype=wp.int32),
        steps: int,
    ):
        """Up to ``steps`` Euler steps of path i, while no distance solve is needed; a step
        that needs one hands the path on (the steps before it kept)."""
        i = wp.tid()
        if store.live[i] == 0 or store.step[i] >= tp.max_steps:
            return
        prm = prms[param_of_seed[i]]
        st = load_state(store, i)
        lean = (prm.formulation == FORMULATION_IFDS and mesh_count == 0 and count > 0 and count <= LOCAL_TERMS
                and not (prm.cull > 0 and count > prm.cull) and warm_usable(warm, i, count))
        hand = int(-1)  # the list the path goes to, or -1
        taken = int(0)
        while taken < steps and hand < 0 and st.live == 1 and st.step < tp.max_steps:
            taken = taken + 1
            st = reach_start(st, i, prm, tp, store.path, store.times)
            if st.live == 0:
                break
            xn = st.x + st.v0 * tp.dt
            if not finite3(xn):
                hand = LIST_FULL
                break
            if not lean:
                hand = LIST_CLEAR
                break
            # sample_field's clearance loop (nearest bound first; a solve only where the bound is
            # below the clearance found and SOLVE_CAP), solving spheres alone (closed form): any
            # other obstacle that needs a solve hands the path on
            first = least_bound(rows, ivec_terms(), count, False, xn)
            clearance = float(CLEARANCE_NONE)
            nearest = int(-1)
            skipped = float(CLEARANCE_NONE)
            decided = bool(True)
            for r in range(count):
                k = visit(r, first)
                cap = wp.min(clearance, SOLVE_CAP)
                lb = clearance_bound(rows, warm, i, k, xn, prm.d0, cap, True)
                if lb < cap:
                    o = load_obstacle(rows, k)
                    if not is_sphere(o):
                        decided = False
                        break
                    c = closest_sphere(o, xn)
                    # stored as sample_field stores it; if the path is handed on, step_clear
                    # reads this exact bound at the same point and may skip the sphere's
                    # solve that the fused kernel makes: the same clearance (only ``nearest``
                    # may differ, -1 for k, on an accepted sample, where it is not used)
                    warm[i, k] = solved_entry(c, xn)
                    e = c.sdist - prm.d0
                    if e < clearance:
                        clearance = e
                        nearest = k
                else:
                    skipped = wp.min(skipped, lb)
            if skipped < clearance:
                clearance = skipped
                nearest = -1
            if not (decided and step_clear_of(st.x, xn, clearance, prm.d0)):
                hand = LIST_CLEAR
                break
            sn = Sample()
            dg = wp.length(prm.goal - xn)
            vt = target_velocity(xn, dg, prm)
            if wp.static(terms > 0):
                sn.v = wp.static(table_terms)(xn, tab, prm, vt, dg)
            else:
                v, bad = local_ifds_terms(xn, rows, count, prm, vt, dg, StartTable())
                sn.v = v
            sn.clearance = clearance
            sn.nearest = nearest
            st = finish_step(st, xn, sn, tp.dt, i, prm, tp, store.path, store.times)
        save_state(store, i, st)
        if hand >= 0:
            lists[hand, wp.atomic_add(counts, hand, 1)] = i

    return step_light


step_light = _make_step_light(0, 0)
_STEP_LIGHT = {}  # (terms, ellipsoid mask) -> unrolled step_light


def step_light_kernel(count: int, ellipsoids: int):
    """The step_light to launch for ``count`` superquadrics and no meshes: unrolled over the
    obstacle table for 1..UNROLL_TERMS of them (``ellipsoids`` the mask of ellipsoid rows;
    one small module each, compiled on first use), else the loop kernel."""
    if not 1 <= count <= UNROLL_TERMS:
        return step_light
    key = (int(count), int(ellipsoids))
    if key not in _STEP_LIGHT:
        _STEP_LIGHT[key] = _make_step_light(*key)
    return _STEP_LIGHT[key]


@wp.kernel(**KERNEL_OPTIONS)
def step_clear(
    rows: wp.array(dtype=obstacle_row),
    count: int,
    meshes: wp.array(dtype=wp.uint64),
    mesh_rows: wp.array2d(dtype=float),
    mesh_count: int,
    prms: wp.array(dtype=FieldParams),
    param_of_seed: wp.array(dtype=wp.int32),
    tp: TraceParams,
    terms: wp.array2d(dtype=wp.vec4),
    warm: wp.array2d(dtype=warm_entry),
    tabs: StartTable,
    store: TraceStore,
    lists: wp.array2d(dtype=wp.int32),
    counts: wp.array(dtype=wp.int32),
    stride: int,
):
    """The Euler end point's sample with its clearance for the paths step_light handed on:
    accept the step outside every shell; else hand the path, with the sample, to step_full.
    Thread j takes list entries j, j + stride, ... (stride: the launch's threads)."""
    j = wp.tid()
    while j < counts[LIST_CLEAR]:
        i = lists[LIST_CLEAR, j]
        prm = prms[param_of_seed[i]]
        st = load_state(store, i)
        xn = st.x + st.v0 * tp.dt
        sn = sample_field(xn, rows, count, meshes, mesh_rows, mesh_count, prm, terms, i, warm, warm_use(st.step), 1,
                          SOLVE_CAP, tabs)
        # one exit (one save_state) for both outcomes: with a return in each, the compiler copied
        # the whole sample_field into both (39k instructions instead of 13k: instruction-cache misses)
        accept = step_clear_of(st.x, xn, sn.clearance, prm.d0)
        if accept:
            st.bad = st.bad + sn.bad
            st = finish_step(st, xn, sn, tp.dt, i, prm, tp, store.path, store.times)
        else:
            # step_full starts from this sample (its solves stored warm answers at xn: solving xn
            # again would start from them, not from the last point's as the fused kernel does)
            st.handed = 1
            st.first = sn
        save_state(store, i, st)
        if not accept:
            lists[LIST_FULL, wp.atomic_add(counts, LIST_FULL, 1)] = i
        j = j + stride


_trace_step_euler = _make_step(False)


@wp.func
def full_steps(
    e: int,
    stride: int,
    rows: wp.array(dtype=obstacle_row),
    count: int,
    meshes: wp.array(dtype=wp.uint64),
    mesh_rows: wp.array2d(dtype=float),
    mesh_count: int,
    prms: wp.array(dtype=FieldParams),
    param_of_seed: wp.array(dtype=wp.int32),
    tp: TraceParams,
    terms: wp.array2d(dtype=wp.vec4),
    warm: wp.array2d(dtype=warm_entry),
    tabs: StartTable,
    store: TraceStore,
    lists: wp.array2d(dtype=wp.int32),
    counts: wp.array(dtype=wp.int32),
):
    """The fused kernel's whole Euler step (shell projections, halvings) for the paths handed
    on to it, entries e, e + stride, ... of lists[LIST_FULL]."""
    j = e
    while j < counts[LIST_FULL]:
        i = lists[LIST_FULL, j]
        prm = prms[param_of_seed[i]]
        st = _trace_step_euler(load_state(store, i), i, rows, count, meshes, mesh_rows, mesh_count, prm, tp, terms,
                               warm, tabs, store.path, store.times)
        save_state(store, i, st)
        j = j + stride


@wp.kernel(**KERNEL_OPTIONS)
def step_full(
    rows: wp.array(dtype=obstacle_row),
    count: int,
    meshes: wp.array(dtype=wp.uint64),
    mesh_rows: wp.array2d(dtype=float),
    mesh_count: int,
    prms: wp.array(dtype=FieldParams),
    param_of_seed: wp.array(dtype=wp.int32),
    tp: TraceParams,
    terms: wp.array2d(dtype=wp.vec4),
    warm: wp.array2d(dtype=warm_entry),
    tabs: StartTable,
    store: TraceStore,
    lists: wp.array2d(dtype=wp.int32),
    counts: wp.array(dtype=wp.int32),
    stride: int,
):
    """full_steps for the paths step_clear handed on (thread j: entries j, j + stride, ...)."""
    full_steps(wp.tid(), stride, rows, count, meshes, mesh_rows, mesh_count, prms, param_of_seed, tp, terms, warm,
               tabs, store, lists, counts)


@wp.kernel(**KERNEL_OPTIONS)
def count_live(store: TraceStore, tp: TraceParams, counts: wp.array(dtype=wp.int32)):
    """counts[2]: paths still live (also those that wait) with steps left."""
    i = wp.tid()
    if (store.live[i] != 0 or store.handed[i] >= WAIT) and store.step[i] < tp.max_steps:
        wp.atomic_add(counts, 2, 1)


@wp.func
def obstacle_floor(rows: wp.array(dtype=obstacle_row), k: int, p: wp.vec3, d0: float, floor: float, cap: float) -> float:
    """A lower bound of obstacle k's clearance at p (m): the larger of ``floor`` and its
    distance_bound, and its slab_bound where that is still below cap; just the floor where p
    may be inside it (bounds of 0 there say nothing about a negative distance)."""
    b = distance_bound(rows, k, p)
    if b <= 0.0:
        return floor
    lb = wp.max(b - d0, floor)
    if lb < cap:
        lb = wp.max(lb, slab_bound(rows, k, p) - d0)
    return lb


@wp.func
def clearance_at(
    p: wp.vec3,
    rows: wp.array(dtype=obstacle_row),
    count: int,
    meshes: wp.array(dtype=wp.uint64),
    mesh_rows: wp.array2d(dtype=float),
    mesh_count: int,
    prm: FieldParams,
    warm: wp.array2d(dtype=warm_entry),
    cap: float,
    floor: float,
):
    """The clearance at p (m) where it is below ``cap``, given ``floor`` ≤ it (m): the obstacle
    of least distance_bound first, then a cold solve only where an obstacle's bound (at least
    the floor) is below cap and the least found. Returns the least solved clearance (an upper
    bound; exact where below cap), a lower bound (exact where the first is below cap and every
    solve converged; else the floor) and the solves that did not converge."""
    found = float(CLEARANCE_NONE)
    low = float(CLEARANCE_NONE)
    bad = int(0)
    first = least_bound(rows, ivec_terms(), count, False, p)
    for r in range(count):
        k = visit(r, first)
        lb = obstacle_floor(rows, k, p, prm.d0, floor, wp.min(found, cap))
        if lb < wp.min(found, cap):
            c = closest_any(load_obstacle(rows, k), p, warm, 0, k, -1, StartTable())
            if c.status != STATUS_CONVERGED:
                bad = bad + 1
            found = wp.min(found, c.sdist - prm.d0)
        else:
            low = wp.min(low, lb)
    for j in range(mesh_count):
        mc = mesh_row_closest(meshes, mesh_rows, j, p)
        found = wp.min(found, mc.sdist - prm.d0)
    if bad > 0:
        return found, floor, bad  # a solve that did not converge gives no lower bound
    return found, wp.max(floor, wp.min(found, low)), bad


@wp.func
def union_gap(p: wp.vec3, qa: wp.vec3, ra: float, qb: wp.vec3, rb: float) -> float:
    """The distance (m) from p to the nearest point outside both balls B(qa, ra) and B(qb, rb)
    (a radius ≤ 0: no ball), less a float32 allowance: obstacle-free balls give a lower
    bound of p's distance to any obstacle, much larger than either ball's alone between
    two overlapping ones (a path moving along an obstacle)."""
    ea = ra - wp.length(p - qa)
    eb = rb - wp.length(p - qb)
    if rb <= 0.0:
        return ea
    if ra <= 0.0:
        return eb
    best = wp.max(ea, eb)
    if best <= 0.0:
        return best
    u = qb - qa
    l = wp.length(u)
    if l <= wp.abs(ra - rb) or l >= ra + rb or l < UNION_GAP_MIN_SPACING * wp.max(ra, rb):
        # nested or apart: the larger gap is one ball's; centres close against the radii: the
        # circle's float32 terms (a, h) lose their digits, and the balls differ by little
        return best
    # the spheres meet in a circle (radius h, at a from qa along u); the nearest point outside
    # both lies on one sphere outside the other ball: its radial point from p, or the circle
    uh = u / l
    a = (l * l + ra * ra - rb * rb) / (2.0 * l)
    h = wp.sqrt(wp.max(ra * ra - a * a, 0.0))
    w = p - qa
    t = wp.dot(w, uh)
    rho = wp.length(w - uh * t)
    circle = wp.sqrt((t - a) * (t - a) + (h - rho) * (h - rho))
    da = circle
    wa = wp.length(w)
    if wa > 0.0:
        if wp.length(qa + w * (ra / wa) - qb) >= rb:
            da = wp.abs(ea)
    else:
        da = ra
    db = circle
    vb = p - qb
    wb = wp.length(vb)
    if wb > 0.0:
        if wp.length(qb + vb * (rb / wb) - qa) >= ra:
            db = wp.abs(eb)
    else:
        db = rb
    return wp.max(best, wp.min(da, db) - 1.0e-6 * (ra + rb))


@wp.func
def clearance_after(prm: FieldParams, count: int) -> bool:
    """Whether a path's least clearance comes from the passes after tracing: "ifds" (its steps
    solve only near a shell) and culled "afm" (its steps solve the left-out obstacles only
    near a shell);
    unculled "afm" steps solve every obstacle at every point, their least is exact."""
    return prm.formulation == FORMULATION_IFDS or (prm.cull > 0 and count > prm.cull)


@wp.func
def clearance_last(prm: FieldParams, count: int, n: wp.array(dtype=wp.int32), status: wp.array(dtype=wp.int32),
                   i: int) -> int:
    """The points of path i that count for its clearance (0 where clearance_after is not):
    all but an appended goal."""
    if not clearance_after(prm, count):
        return 0
    last = n[i]
    if status[i] == STATUS_REACHED:
        last = last - 1
    return last


@wp.kernel(**KERNEL_OPTIONS)
def clearance_start(prms: wp.array(dtype=FieldParams), param_of_seed: wp.array(dtype=wp.int32), count: int,
                    clearance: wp.array(dtype=float)):
    """The paths of clearance_after: no least clearance yet (the passes lower it)."""
    i = wp.tid()
    if clearance_after(prms[param_of_seed[i]], count):
        clearance[i] = CLEARANCE_NONE


@wp.kernel(**KERNEL_OPTIONS)
def clearance_first(
    rows: wp.array(dtype=obstacle_row),
    count: int,
    meshes: wp.array(dtype=wp.uint64),
    mesh_rows: wp.array2d(dtype=float),
    mesh_count: int,
    prms: wp.array(dtype=FieldParams),
    param_of_seed: wp.array(dtype=wp.int32),
    warm: wp.array2d(dtype=warm_entry),
    path: wp.array2d(dtype=wp.vec3),
    n: wp.array(dtype=wp.int32),
    status: wp.array(dtype=wp.int32),
    low: wp.array2d(dtype=float),
    clearance: wp.array(dtype=float),
    bad: wp.array(dtype=wp.int32),
):
    """The least clearance's first pass (afm.paths.TraceLaunch.least_clearance): path i's every
    CLEARANCE_STRIDE-th point in turn (clearance_at, capped by the least so far, with the
    floor of the last point's obstacle-free ball); each point's lower bound into
    ``low[i, j / CLEARANCE_REFINE]``, the least into clearance[i] (m)."""
    i = wp.tid()
    prm = prms[param_of_seed[i]]
    last = clearance_last(prm, count, n, status, i)
    big = float(CLEARANCE_NONE)
    pa = wp.vec3()
    la = -big  # the last visited point and its lower bound
    nb = int(0)
    j = int(0)
    while j < last:
        p = path[i, j]
        cap = clearance[i]
        floor = union_gap(p, pa, la + prm.d0, p, -1.0) - prm.d0
        at = floor
        if floor < cap:
            found, lo, b_ = clearance_at(p, rows, count, meshes, mesh_rows, mesh_count, prm, warm, cap, floor)
            nb = nb + b_
            at = lo
            if found < cap:
                clearance[i] = found
        low[i, j // CLEARANCE_REFINE] = at
        pa = p
        la = at
        j = j + CLEARANCE_STRIDE
    if nb > 0:
        bad[i] = bad[i] + nb


@wp.kernel(**KERNEL_OPTIONS)
def clearance_mark(
    rows: wp.array(dtype=obstacle_row),
    count: int,
    meshes: wp.array(dtype=wp.uint64),
    mesh_rows: wp.array2d(dtype=float),
    mesh_count: int,
    prms: wp.array(dtype=FieldParams),
    param_of_seed: wp.array(dtype=wp.int32),
    path: wp.array2d(dtype=wp.vec3),
    n: wp.array(dtype=wp.int32),
    status: wp.array(dtype=wp.int32),
    stride: int,
    low: wp.array2d(dtype=float),
    clearance: wp.array(dtype=float),
    items: wp.array(dtype=wp.vec3i),
    item_count: wp.array(dtype=wp.int32),
):
    """A finer pass of the least clearance, thread (i, m) for path i's point j = m·stride (the
    points of the coarser passes, multiples of stride·CLEARANCE_REFINE, excepted): the floor
    from the obstacle-free balls of the coarser pass's neighbours on either side (union_gap);
    where it is below the least so far, every obstacle whose bound is too becomes an item
    (i, j, k) for clearance_solve (no solver here: few registers, every thread busy); meshes
    are queried at once. The point's lower bound (the floor, the bounds of the obstacles
    left out, the meshes') into ``low[i, j / CLEARANCE_REFINE]``, which clearance_solve lowers to
    its answers. More items than ``items`` holds are counted, not stored (the host runs the
    pass again with room)."""
    i, m = wp.tid()
    j = m * stride
    prm = prms[param_of_seed[i]]
    last = clearance_last(prm, count, n, status, i)
    block = stride * CLEARANCE_REFINE
    if j >= last or j % block == 0:
        return
    j0 = j - j % block
    p = path[i, j]
    rb = float(-1.0)
    pb = p
    if j0 + block < last:
        pb = path[i, j0 + block]
        rb = low[i, (j0 + block) // CLEARANCE_REFINE] + prm.d0
    floor = union_gap(p, path[i, j0], low[i, j0 // CLEARANCE_REFINE] + prm.d0, pb, rb) - prm.d0
    cap = clearance[i]
    at = floor
    if floor < cap:
        left = float(CLEARANCE_NONE)
        for k in range(count):
            lb = obstacle_floor(rows, k, p, prm.d0, floor, cap)
            if lb < cap:
                slot = wp.atomic_add(item_count, 0, 1)
                if slot < items.shape[0]:
                    items[slot] = wp.vec3i(i, j, k)
            else:
                left = wp.min(left, lb)
        for g in range(mesh_count):
            mc = mesh_row_closest(meshes, mesh_rows, g, p)
            e = mc.sdist - prm.d0
            left = wp.min(left, e)
            if e < cap:
                wp.atomic_min(clearance, i, e)
        at = wp.max(floor, left)
    if j % CLEARANCE_REFINE == 0:
        low[i, j // CLEARANCE_REFINE] = at


@wp.kernel(**KERNEL_OPTIONS)
def clearance_solve(
    rows: wp.array(dtype=obstacle_row),
    prms: wp.array(dtype=FieldParams),
    param_of_seed: wp.array(dtype=wp.int32),
    warm: wp.array2d(dtype=warm_entry),
    path: wp.array2d(dtype=wp.vec3),
    items: wp.array(dtype=wp.vec3i),
    item_count: wp.array(dtype=wp.int32),
    stride: int,
    low: wp.array2d(dtype=float),
    clearance: wp.array(dtype=float),
    bad: wp.array(dtype=wp.int32),
):
    """The distance solves clearance_mark listed (cold; thread t: items t, t + stride, ...):
    each answer lowers its path's least clearance (m) and its point's lower bound (to none
    where the solve did not converge)."""
    t = wp.tid()
    total = wp.min(item_count[0], items.shape[0])
    while t < total:
        it = items[t]
        i = it[0]
        j = it[1]
        k = it[2]
        c = closest_any(load_obstacle(rows, k), path[i, j], warm, 0, k, -1, StartTable())
        e = c.sdist - prms[param_of_seed[i]].d0
        wp.atomic_min(clearance, i, e)
        if c.status != STATUS_CONVERGED:
            wp.atomic_add(bad, i, 1)
            e = -CLEARANCE_NONE  # the best distance found bounds nothing from below
        if j % CLEARANCE_REFINE == 0:
            wp.atomic_min(low, i, j // CLEARANCE_REFINE, e)
        t = t + stride
