"""The stepped "afm" tracer in passes over pairs, for scenes of a few superquadrics with start
tables (afm/paths.py ``prepare_batch(pairs=...)``).

Per Euler step of every live path, the end point xn = x + v_d(x) Δt is sampled as in
kernels/pairs.py, the distance solves one thread per (obstacle, path):

1. ``step_pairs_kernel(kind)``: one kind of obstacle's solves (surfaces of revolution, the
   others), each from the start closest_any would take (an ellipsoid's last answer on warm
   steps, else the start table's blend), by that kind's warm solve alone; the answer is
   kept in the warm buffer where a later solve reads it (field.py keep_warm), the term
   (P v_T, η), the normal and the signed distance written at the path's index. A pair in a
   cell of mixed answers is listed for its kind's
2. ``step_lean_pairs_kernel(kinds)``, every kind in one launch: warm from every kind of
   start in the cell (closest_any's closest_started_warm with the pair's kind of solver
   alone), kept (as in 1) where that converges. A pair with no start (no table entry) or
   whose solve in 1 or 2 did not converge is listed for closest_any, and its path waits
   (kernels/trace.py WAIT; 2 marks the paths of the pairs 1 listed, step_mark_pairs where
   the mixed cells go to closest_any too, as on the CPU) for
3. ``step_combine_kernel``: one thread per path, the spheres' terms and distances in closed
   form, the combination with every index static, the clearance; an end point outside every
   shell is accepted (kernels/trace.py finish_step), one inside a shell or not finite goes
   with this sample to the fused kernel's halvings and projections in
4. ``step_tail_pairs``: closest_any itself (the fused kernel's solve) for the listed pairs,
   then the fused step (kernels/trace.py full_steps) of the paths handed on, in one launch
   (not the same paths: a path that waits is not combined). A path that waited is skipped by
   the next round's solves (its live is 0), its pairs kept, and combined in that round.

A round is one launch shorter than with closest_any before the combination in a launch of
its own (nearly always with nothing to do); a path that has a pair for closest_any takes
one round more for that step. The solve launches (1) neither check nor mark a wait: on an
H100 that check and mark cost more than the launch saved (benchmarks/README.md). The lists'
counts need no memset per round (a graph node each): 1 clears the paths the round before
handed on, 3 the pairs' list lengths for the next round but this round's closest_any
lists (two per parity of the round: the rounds of a trace are counted from 0 in launches of
an even count, afm/paths.py).

Every solve is the fused kernel's (the same start, warm state and Gauss-Newton: closest_any
where the warm solves do not converge), so are the combination and the tests: on
the CPU the paths are the fused tracer's bit for bit; on a GPU each kernel is another
compilation, where a last bit may round otherwise. Only the warm entries that any_start
reads are kept (field.py warm_read: unculled "afm" reads no other obstacle's), which spares
each step a 32-byte store per pair of the others.
Units: m, s, m/s.
"""

import warp as wp

from .field import FieldParams, _static_combine, afm_term, obstacle_table, table_obstacle, target_velocity, vec_terms
from .field import CLEARANCE_NONE, Sample, any_start, closest_any, keep_warm, warm_entry
from .geometry import (
    STATUS_CONVERGED,
    Closest,
    Superquadric,
    closest_general_warm,
    closest_sphere,
    load_obstacle,
    obstacle_row,
)
from .pairs import KIND_GENERAL, KIND_REVOLUTION, OPTIONS, combine_slots, warm_revolution
from .starts import CHART_MIXED, StartTable, started
from .trace import (
    KERNEL_OPTIONS,
    LIST_CLEAR,
    LIST_FULL,
    TraceParams,
    TraceStore,
    WAIT,
    finish_step,
    finite3,
    full_steps,
    load_state,
    reach_start,
    save_moved,
    step_clear_of,
    warm_use,
)


MIXED_COUNTS = wp.constant(4)  # the lists' counts: closest_any's two (step_pairs', the lean solves') per round parity, then each kind's mixed cells'

# the warm solve closest_from makes first, per kind: where it converges, closest_any's answer
_SOLVERS = {KIND_REVOLUTION: warm_revolution, KIND_GENERAL: closest_general_warm}
_STEP_PAIRS = {}  # (kind, registers) -> kernel
_STEP_LEAN_PAIRS = {}  # kinds -> kernel


@wp.func
def write_pair(pair_terms: wp.array2d(dtype=wp.vec4), pair_near: wp.array2d(dtype=wp.vec4), r: int, i: int,
               o: Superquadric, c: Closest, xn: wp.vec3, prm: FieldParams):
    """Pair (r, i)'s term (P v_T, η) at xn, and the normal and signed distance of its solve c."""
    pair_terms[r, i] = afm_term(o, c, target_velocity(xn, wp.length(prm.goal - xn), prm), prm)
    pair_near[r, i] = wp.vec4(c.normal[0], c.normal[1], c.normal[2], c.sdist)


def _check_kind(kind: int) -> None:
    if kind not in _SOLVERS:
        raise ValueError(f"kind must be one of {sorted(_SOLVERS)}, got {kind!r}")


@wp.func
def listed_pair(code: int, n: int):
    """(pair row r, path i) of a listed entry r * n + i."""
    r = code // n
    return r, code - r * n


@wp.func
def listed_end(code: int, n: int, store: TraceStore, tp: TraceParams):
    """(pair row r, path i, the path's Euler end point) of a listed entry r * n + i."""
    r, i = listed_pair(code, n)
    return r, i, store.x[i] + store.v0[i] * tp.dt


@wp.func
def wait_for_rest(store: TraceStore, i: int, tag: int):
    """Path i waits for closest_any (its live 0, its handed ``tag``: WAIT + the round's parity)."""
    store.live[i] = 0
    store.handed[i] = tag


@wp.func
def mark_listed(e: int, threads: int, rest: wp.array(dtype=wp.int32), rest_count: wp.array(dtype=wp.int32), n: int,
                store: TraceStore, tag: int):
    """wait_for_rest for the paths of entries e, e + threads, ... of closest_any's list ``rest``
    (r * n + i: path i)."""
    j = e
    while j < rest_count[0]:
        r, i = listed_pair(rest[j], n)
        wait_for_rest(store, i, tag)
        j = j + threads


def step_pairs_kernel(kind: int, registers: int | None = None):
    """The first pass of a step for one kind of obstacle (kernels/pairs.py KIND_REVOLUTION or
    KIND_GENERAL), at most ``registers`` registers per thread on CUDA (None: the compiler's
    choice)."""
    _check_kind(kind)
    if (kind, registers) in _STEP_PAIRS:
        return _STEP_PAIRS[kind, registers]
    solve = _SOLVERS[kind]

    @wp.kernel(cuda_max_registers=registers, module="unique", module_options=OPTIONS)
    def step_pairs(
        rows: wp.array(dtype=obstacle_row),
        prms: wp.array(dtype=FieldParams),
        param_of_seed: wp.array(dtype=wp.int32),
        tp: TraceParams,
        warm: wp.array2d(dtype=warm_entry),
        tabs: StartTable,
        store: TraceStore,
        solved: wp.array(dtype=wp.int32),
        pair_rows: wp.array(dtype=wp.int32),
        pair_terms: wp.array2d(dtype=wp.vec4),
        pair_near: wp.array2d(dtype=wp.vec4),
        mixed: wp.array(dtype=wp.int32),
        mixed_count: wp.array(dtype=wp.int32),
        rest: wp.array(dtype=wp.int32),
        rest_count: wp.array(dtype=wp.int32),
        handed: wp.array(dtype=wp.int32),
    ):
        """Obstacle solved[s] (pair row r = pair_rows[s]) at path i's Euler end point: its
        term into pair_terms[r, i], its normal and signed distance into pair_near[r, i]; else
        r * n + i (n paths) appended to ``mixed`` (a cell of mixed answers) or ``rest``.
        Thread (0, 0) clears the counts of the paths the last step handed on (``handed``:
        kernels/trace.py LIST_CLEAR, LIST_FULL; consumed by then). Launched over (slots, paths)."""
        s, i = wp.tid()
        if s == 0 and i == 0:
            handed[LIST_CLEAR] = 0
            handed[LIST_FULL] = 0
        # every load that needs no other first, before the path's first branch: one wait for them all
        live = store.live[i]
        step = store.step[i]
        x = store.x[i]
        v0 = store.v0[i]
        k = solved[s]
        r = pair_rows[s]
        if live == 0 or step >= tp.max_steps:
            return
        xn = x + v0 * tp.dt
        if not finite3(xn):
            return  # step_combine hands the path to step_full
        o = load_obstacle(rows, k)
        u, t, chart = any_start(o, xn, warm, i, k, warm_use(step), tabs)
        if chart == CHART_MIXED:
            mixed[wp.atomic_add(mixed_count, 0, 1)] = r * pair_terms.shape[1] + i
            return
        if chart < 0:
            rest[wp.atomic_add(rest_count, 0, 1)] = r * pair_terms.shape[1] + i
            return
        c = wp.static(solve)(o, xn, u, t, chart)
        if c.status != STATUS_CONVERGED:
            rest[wp.atomic_add(rest_count, 0, 1)] = r * pair_terms.shape[1] + i
            return
        if wp.static(kind == KIND_GENERAL):  # no surface of revolution's is read
            keep_warm(warm, i, k, o, c, xn)
        write_pair(pair_terms, pair_near, r, i, o, c, xn, prms[param_of_seed[i]])

    _STEP_PAIRS[kind, registers] = step_pairs
    return step_pairs


_LEAN_LIST = {}  # kind -> wp.func


def _lean_list(kind: int):
    """lean_list(q, e, ...): thread e's share of kind ``kind``'s list (plan index q) in a
    step_lean_pairs launch, with that kind's solver."""
    _check_kind(kind)
    if kind in _LEAN_LIST:
        return _LEAN_LIST[kind]
    closest = started(_SOLVERS[kind], True)

    @wp.func
    def lean_list(q: int, e: int, rows: wp.array(dtype=obstacle_row), prms: wp.array(dtype=FieldParams),
                  param_of_seed: wp.array(dtype=wp.int32), tp: TraceParams, warm: wp.array2d(dtype=warm_entry),
                  tabs: StartTable, store: TraceStore, pair_obstacle: wp.array(dtype=wp.int32),
                  mixed: wp.array(dtype=wp.int32), mixed_first: wp.array(dtype=wp.int32),
                  counts: wp.array(dtype=wp.int32), threads: int, pair_terms: wp.array2d(dtype=wp.vec4),
                  pair_near: wp.array2d(dtype=wp.vec4), rest: wp.array(dtype=wp.int32),
                  rest_count: wp.array(dtype=wp.int32), tag: int):
        m = counts[MIXED_COUNTS + q]
        n = pair_terms.shape[1]
        j = e
        if q == 1:
            j = threads - 1 - e
        while j < m:
            code = mixed[mixed_first[q] + j]
            j = j + threads
            r, i, xn = listed_end(code, n, store, tp)
            k = pair_obstacle[r]
            o = load_obstacle(rows, k)
            c = wp.static(closest)(o, xn, tabs, k)
            if c.status != STATUS_CONVERGED:
                rest[wp.atomic_add(rest_count, 0, 1)] = code
                wait_for_rest(store, i, tag)
                continue
            if wp.static(kind == KIND_GENERAL):  # no surface of revolution's is read
                keep_warm(warm, i, k, o, c, xn)
            write_pair(pair_terms, pair_near, r, i, o, c, xn, prms[param_of_seed[i]])

    _LEAN_LIST[kind] = lean_list
    return lean_list


def step_lean_pairs_kernel(kinds: tuple):
    """The pairs that step_pairs found in cells of mixed answers, of every kind of the plan
    ``kinds`` (one or two kinds; one launch)."""
    key = tuple(kinds)
    if key in _STEP_LEAN_PAIRS:
        return _STEP_LEAN_PAIRS[key]
    if not 1 <= len(key) <= 2 or len(set(key)) != len(key):
        raise ValueError(f"kinds must be one or two distinct kinds, got {kinds!r}")
    first = _lean_list(key[0])
    second = _lean_list(key[-1])
    two = len(key) == 2

    @wp.kernel(module="unique", module_options=OPTIONS)
    def step_lean_pairs(
        rows: wp.array(dtype=obstacle_row),
        prms: wp.array(dtype=FieldParams),
        param_of_seed: wp.array(dtype=wp.int32),
        tp: TraceParams,
        warm: wp.array2d(dtype=warm_entry),
        tabs: StartTable,
        store: TraceStore,
        pair_obstacle: wp.array(dtype=wp.int32),
        mixed: wp.array(dtype=wp.int32),
        mixed_first: wp.array(dtype=wp.int32),
        counts: wp.array(dtype=wp.int32),
        threads: int,
        pair_terms: wp.array2d(dtype=wp.vec4),
        pair_near: wp.array2d(dtype=wp.vec4),
        rest: wp.array(dtype=wp.int32),
        rest_count: wp.array(dtype=wp.int32),
        listed: wp.array(dtype=wp.int32),
        listed_count: wp.array(dtype=wp.int32),
        tag: int,
    ):
        """Kind q's entries r * n + i, mixed[mixed_first[q] + j] for j < counts[MIXED_COUNTS + q],
        solved warm from every kind of start in their cells, as closest_any solves them first;
        where that does not converge, appended to ``rest`` for closest_any, and the path waits
        (wait_for_rest, ``tag``). Thread e takes j = e, e + threads, ... of the first kind and
        j = threads - 1 - e, ... of the second (one entry each while a list is shorter than
        ``threads``), then marks its share of the paths that step_pairs listed for closest_any
        (``listed``; mark_listed)."""
        e = wp.tid()
        wp.static(first)(0, e, rows, prms, param_of_seed, tp, warm, tabs, store, pair_obstacle, mixed, mixed_first,
                         counts, threads, pair_terms, pair_near, rest, rest_count, tag)
        if wp.static(two):
            wp.static(second)(1, e, rows, prms, param_of_seed, tp, warm, tabs, store, pair_obstacle, mixed,
                              mixed_first, counts, threads, pair_terms, pair_near, rest, rest_count, tag)
        mark_listed(e, threads, listed, listed_count, pair_terms.shape[1], store, tag)

    _STEP_LEAN_PAIRS[key] = step_lean_pairs
    return step_lean_pairs


@wp.kernel(**KERNEL_OPTIONS)
def step_mark_pairs(store: TraceStore, listed: wp.array(dtype=wp.int32), listed_count: wp.array(dtype=wp.int32),
                    n: int, threads: int, tag: int):
    """Where the mixed cells' pairs are not solved lean (on the CPU): mark_listed after the
    solve launches."""
    mark_listed(wp.tid(), threads, listed, listed_count, n, store, tag)


@wp.func
def solve_listed(e: int, threads: int, rows: wp.array(dtype=obstacle_row), prms: wp.array(dtype=FieldParams),
                 param_of_seed: wp.array(dtype=wp.int32), tp: TraceParams, warm: wp.array2d(dtype=warm_entry),
                 tabs: StartTable, store: TraceStore, pair_obstacle: wp.array(dtype=wp.int32),
                 rest: wp.array(dtype=wp.int32), rest_count: wp.array(dtype=wp.int32),
                 pair_terms: wp.array2d(dtype=wp.vec4), pair_near: wp.array2d(dtype=wp.vec4),
                 bad: wp.array(dtype=wp.int32)):
    """closest_any for entries e, e + threads, ... of ``rest``, as the fused kernel solves them;
    bad[i] counts path i's solves that did not converge (the combination reads and clears it)."""
    j = e
    m = rest_count[0]
    n = pair_terms.shape[1]
    while j < m:
        code = rest[j]
        j = j + threads
        r, i, xn = listed_end(code, n, store, tp)
        k = pair_obstacle[r]
        o = load_obstacle(rows, k)
        c = closest_any(o, xn, warm, i, k, warm_use(store.step[i]), tabs)
        if c.status != STATUS_CONVERGED:
            wp.atomic_add(bad, i, 1)
        write_pair(pair_terms, pair_near, r, i, o, c, xn, prms[param_of_seed[i]])


@wp.kernel(**KERNEL_OPTIONS)
def step_tail_pairs(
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
    pair_obstacle: wp.array(dtype=wp.int32),
    listed: wp.array(dtype=wp.int32),
    listed_count: wp.array(dtype=wp.int32),
    rest: wp.array(dtype=wp.int32),
    rest_count: wp.array(dtype=wp.int32),
    threads: int,
    pair_terms: wp.array2d(dtype=wp.vec4),
    pair_near: wp.array2d(dtype=wp.vec4),
    bad: wp.array(dtype=wp.int32),
    lists: wp.array2d(dtype=wp.int32),
    counts: wp.array(dtype=wp.int32),
):
    """After the combination: the pairs step_pairs (``listed``) and step_lean_pairs (``rest``)
    listed for closest_any, solved (solve_listed) for the next round's combination (their
    paths wait); then the fused step (kernels/trace.py full_steps) of the paths the
    combination handed on (not the same paths: a path that waits is not combined). Thread e
    takes entries e, e + threads, ... of each list."""
    e = wp.tid()
    solve_listed(e, threads, rows, prms, param_of_seed, tp, warm, tabs, store, pair_obstacle, listed, listed_count,
                 pair_terms, pair_near, bad)
    solve_listed(e, threads, rows, prms, param_of_seed, tp, warm, tabs, store, pair_obstacle, rest, rest_count,
                 pair_terms, pair_near, bad)
    full_steps(e, threads, rows, count, meshes, mesh_rows, mesh_count, prms, param_of_seed, tp, terms, warm, tabs,
               store, lists, counts)


_STEP_COMBINE = {}  # (terms, sphere mask, registers) -> kernel


def step_combine_kernel(terms: int, spheres: int, registers: int | None = None):
    """The last pass of a step for ``terms`` obstacles (1..UNROLL_TERMS), bit s of
    ``spheres`` set where row s is a sphere (closed form here; the others are the pair
    arrays' rows in row order); ``registers``: as step_pairs_kernel's. One small module per
    (terms, spheres, registers)."""
    (n, mask), slot = combine_slots(terms, spheres)  # slot: row s -> pair row
    key = (n, mask, registers)
    if key in _STEP_COMBINE:
        return _STEP_COMBINE[key]
    combine_n = _static_combine(n)

    @wp.kernel(cuda_max_registers=registers, module="unique", module_options=OPTIONS)
    def step_combine(
        tab: obstacle_table,
        prms: wp.array(dtype=FieldParams),
        param_of_seed: wp.array(dtype=wp.int32),
        tp: TraceParams,
        store: TraceStore,
        pair_terms: wp.array2d(dtype=wp.vec4),
        pair_near: wp.array2d(dtype=wp.vec4),
        bad: wp.array(dtype=wp.int32),
        lists: wp.array2d(dtype=wp.int32),
        counts: wp.array(dtype=wp.int32),
        pair_counts: wp.array(dtype=wp.int32),
        last_counts: wp.array(dtype=wp.int32),
        tag: int,
    ):
        """Path i's step from its pair terms: accepted where the end point keeps
        CLEARANCE_MARGIN, else handed to step_full with this sample (as step_clear hands it).
        A path that waits for closest_any since this round (handed[i] = ``tag``: wait_for_rest)
        is not combined; one that waited since the round before is (its pairs solved since),
        and goes on. Thread 0 copies the round's list lengths ``pair_counts`` (closest_any's
        two lists of this round's parity, then the mixed cells') into ``last_counts`` and clears
        them for the next round, but this round's closest_any lists (read after this launch)."""
        i = wp.tid()
        p = tag - WAIT
        if i == 0:
            last_counts[0] = pair_counts[2 * p] + pair_counts[2 * p + 1]
            pair_counts[2 - 2 * p] = 0  # the round before's, read by then
            pair_counts[3 - 2 * p] = 0
            for q in range(MIXED_COUNTS, pair_counts.shape[0]):
                last_counts[q - MIXED_COUNTS + 1] = pair_counts[q]
                pair_counts[q] = 0
        # the path's loads before its first branch: one wait for them all
        st = load_state(store, i)
        pi = param_of_seed[i]
        nb = bad[i]
        waited = st.live == 0 and st.handed == WAIT + 1 - p  # since the round before
        if (st.live == 0 and not waited) or st.step >= tp.max_steps:
            return
        prm = prms[pi]
        was = st  # a copy (structs are values)
        if waited:
            st.live = 1
            st.handed = 0
        st = reach_start(st, i, prm, tp, store.path, store.times)
        bad[i] = 0
        hand = int(-1)
        if st.live == 1:
            xn = st.x + st.v0 * tp.dt
            if not finite3(xn):
                hand = LIST_FULL
            else:
                vt = target_velocity(xn, wp.length(prm.goal - xn), prm)
                vx = vec_terms()
                vy = vec_terms()
                vz = vec_terms()
                ve = vec_terms()
                sn = Sample()
                sn.clearance = CLEARANCE_NONE
                sn.nearest = -1
                for s in range(wp.static(n)):
                    t = wp.vec4()
                    near = wp.vec4()  # (normal, signed distance)
                    if wp.static((mask >> s) & 1 == 1):
                        o = table_obstacle(tab, s)
                        c = closest_sphere(o, xn)
                        t = afm_term(o, c, vt, prm)
                        near = wp.vec4(c.normal[0], c.normal[1], c.normal[2], c.sdist)
                    else:
                        t = pair_terms[wp.static(slot[s]), i]
                        near = pair_near[wp.static(slot[s]), i]
                    vx[s] = t[0]
                    vy[s] = t[1]
                    vz[s] = t[2]
                    ve[s] = t[3]
                    if near[3] - prm.d0 < sn.clearance:
                        sn.clearance = near[3] - prm.d0
                        sn.nearest = s
                        sn.normal = wp.vec3(near[0], near[1], near[2])
                        sn.sdist = near[3]
                sn.v = combine_n(vx, vy, vz, ve, wp.vec4(0.0, 0.0, 0.0, 0.0))
                sn.bad = nb
                if step_clear_of(st.x, xn, sn.clearance, prm.d0):
                    st.bad = st.bad + nb
                    st = finish_step(st, xn, sn, tp.dt, i, prm, tp, store.path, store.times)
                else:
                    # the fused step's halvings and projections from this sample (trace_step
                    # counts its non-converged solves)
                    st.handed = 1
                    st.first = sn
                    hand = LIST_FULL
        save_moved(store, i, st, was)
        if hand >= 0:
            lists[hand, wp.atomic_add(counts, hand, 1)] = i

    _STEP_COMBINE[key] = step_combine
    return step_combine
