"""The "afm" field in passes over pairs, for scenes of a few superquadrics with start tables.

1. ``solve_pairs_kernel``: one thread per (tabled obstacle, point), the warm distance solve
   from the blend of the point's cell and the obstacle's term (P_k v_T, η_k) into a pair
   array (16 B, at the point's index); a pair in a cell of mixed answers is listed for 2, a
   pair whose solve did not converge or that has no start for 3. The threads may take the
   points in an order (a space-filling curve's: neighbouring threads take the same branches).
2. ``lean_pairs_kernel``: the pairs of mixed cells warm from every kind of start in the cell,
   one kernel per kind of solver; those that do not converge are listed for
3. ``cold_pairs``: those pairs solved as the full kernel solves them (warm, then cold).
4. a ``combine_pairs_kernel``: one thread per point, the spheres' terms in closed form, the
   others read back, combined with every index static (the terms in registers).

On a GPU a solve runs without the terms and weights of the other obstacles in the thread
(no run-time-indexed arrays in local memory), each kind of solver with its own registers,
and a pair that needs more than one start costs that pair's solves alone. Units: m, m/s.
"""

import warp as wp

from .options import FAST

OPTIONS = dict(FAST)  # also of the kernels in modules of their own
wp.set_module_options(OPTIONS)

from .field import (
    FieldParams,
    _static_combine,
    afm_term,
    obstacle_table,
    table_obstacle,
    target_velocity,
    vec_terms,
    UNROLL_TERMS,
)
from .geometry import (
    STATUS_CONVERGED,
    Closest,
    Superquadric,
    closest_general_warm,
    closest_revolution_warm,
    closest_sphere,
    closest_warm,
    load_obstacle,
    obstacle_row,
)
from .starts import CHART_MIXED, StartTable, closest_started, started


KIND_ANY = 0  # solve_pairs_kernel: any superquadric (closest_warm)
KIND_REVOLUTION = 1  # surfaces of revolution alone (a = b, d = e = 1)
KIND_GENERAL = 2  # the others (not spheres, not of revolution)


@wp.func
def warm_revolution(o: Superquadric, xw: wp.vec3, u_w: float, t_w: float, chart_w: int) -> Closest:
    """closest_revolution_warm with closest_warm's arguments (the azimuth is the point's)."""
    return closest_revolution_warm(o, xw, t_w, chart_w)


_SOLVERS = {KIND_ANY: closest_warm, KIND_REVOLUTION: warm_revolution, KIND_GENERAL: closest_general_warm}
_SOLVE_PAIRS = {}  # (kind, registers, single) -> kernel


def solve_pairs_kernel(kind: int = KIND_ANY, registers: int | None = None, single: bool = False):
    """The first pass, compiled with one kind of warm solver alone (KIND_ANY: closest_warm;
    KIND_REVOLUTION, KIND_GENERAL: that kind's, fewer registers on a GPU), at most
    ``registers`` registers per thread on CUDA (None: the compiler's choice); ``single``:
    one solve from the blend alone, the cells of mixed answers listed for lean_pairs_kernel
    (fewer registers again). The host launches each kind on its own obstacles."""
    if kind not in _SOLVERS:
        raise ValueError(f"kind must be one of {sorted(_SOLVERS)}, got {kind!r}")
    key = (kind, registers, bool(single))
    if key in _SOLVE_PAIRS:
        return _SOLVE_PAIRS[key]
    closest = started(_SOLVERS[kind], True, single)

    # one small module per variant, with this module's options (CUDA fast math)
    @wp.kernel(cuda_max_registers=registers, module="unique", module_options=OPTIONS)
    def solve_pairs(
        points: wp.array(dtype=wp.vec3),
        rows: wp.array(dtype=obstacle_row),
        prm: FieldParams,
        st: StartTable,
        solved: wp.array(dtype=wp.int32),
        pair_rows: wp.array(dtype=wp.int32),
        order: wp.array(dtype=wp.int32),
        ordered: int,
        pair_terms: wp.array2d(dtype=wp.vec4),
        todo: wp.array(dtype=wp.int32),
        todo_count: wp.array(dtype=wp.int32),
        left: wp.array(dtype=wp.int32),
        left_count: wp.array(dtype=wp.int32),
    ):
        """pair_terms[r, i] = (P v_T, η) of obstacle solved[s] (r = pair_rows[s]) at point i,
        warm from its start table; instead, r * n + i (n points) is appended to ``todo``
        (todo_count[0] entries: for lean_pairs) where the cell holds mixed answers and the
        kernel solves from one start alone, else to ``left`` (for cold_pairs) where the solve
        did not converge or had no start. Launched over (slots, points): a warp takes one
        obstacle; thread j takes point i = order[j] where ordered = 1 (neighbouring points,
        the same branches), else i = j."""
        s, j = wp.tid()
        i = j
        if ordered != 0:
            i = order[j]
        p = points[i]
        k = solved[s]
        o = load_obstacle(rows, k)
        c = wp.static(closest)(o, p, st, k)
        r = pair_rows[s]
        if c.status != STATUS_CONVERGED:
            code = r * pair_terms.shape[1] + i
            if c.chart == CHART_MIXED:
                todo[wp.atomic_add(todo_count, 0, 1)] = code
            else:
                left[wp.atomic_add(left_count, 0, 1)] = code
            return
        vt = target_velocity(p, wp.length(prm.goal - p), prm)
        pair_terms[r, i] = afm_term(o, c, vt, prm)

    _SOLVE_PAIRS[key] = solve_pairs
    return solve_pairs


def _listed_pairs(lean: bool, kind: int = KIND_ANY):
    """lean_pairs_kernel(kind) (lean = True) or cold_pairs."""
    closest = started(_SOLVERS[kind], True) if lean else closest_started

    # the lean kernels one module each (a kind's solver alone), with this module's options
    @wp.kernel(module="unique" if lean else None, module_options=OPTIONS if lean else None)
    def listed_pairs(
        points: wp.array(dtype=wp.vec3),
        rows: wp.array(dtype=obstacle_row),
        prm: FieldParams,
        st: StartTable,
        pair_obstacle: wp.array(dtype=wp.int32),
        todo: wp.array(dtype=wp.int32),
        todo_count: wp.array(dtype=wp.int32),
        threads: int,
        pair_terms: wp.array2d(dtype=wp.vec4),
        bad: wp.array(dtype=wp.int32),
        left: wp.array(dtype=wp.int32),
        left_count: wp.array(dtype=wp.int32),
    ):
        """The pairs listed in ``todo`` (entries r * n + i, todo_count[0] of them; ``threads``
        threads take them in turn, their number being on the device only). cold_pairs solves
        each as the full kernel does (closest_started: warm, then cold where that does not
        converge) and counts in bad[i] the solves of point i that still did not converge
        (zeroed before); lean_pairs solves each warm from every kind of start in its cell
        (closest_started_warm) and lists the pairs where that does not converge in ``left``
        (left_count[0]) for cold_pairs."""
        e = wp.tid()
        m = todo_count[0]
        n = pair_terms.shape[1]
        while e < m:
            code = todo[e]
            r = code // n
            i = code - r * n
            p = points[i]
            k = pair_obstacle[r]
            o = load_obstacle(rows, k)
            c = wp.static(closest)(o, p, st, k)
            e = e + threads
            if c.status != STATUS_CONVERGED:
                if wp.static(lean):
                    left[wp.atomic_add(left_count, 0, 1)] = code
                    continue
                wp.atomic_add(bad, i, 1)
            vt = target_velocity(p, wp.length(prm.goal - p), prm)
            pair_terms[r, i] = afm_term(o, c, vt, prm)

    return listed_pairs


cold_pairs = _listed_pairs(False)
_LEAN_PAIRS = {}  # kind -> kernel


def lean_pairs_kernel(kind: int = KIND_ANY):
    """lean_pairs with one kind of warm solver alone (as solve_pairs_kernel; KIND_ANY:
    closest_started_warm): the host lists each kind's pairs apart."""
    if kind not in _SOLVERS:
        raise ValueError(f"kind must be one of {sorted(_SOLVERS)}, got {kind!r}")
    if kind not in _LEAN_PAIRS:
        _LEAN_PAIRS[kind] = _listed_pairs(True, kind)
    return _LEAN_PAIRS[kind]


_COMBINE_PAIRS = {}  # (terms, sphere mask) -> kernel


def combine_slots(terms: int, spheres: int):
    """((terms, spheres), the pair row of each obstacle row) of a combining kernel for
    ``terms`` obstacles (1..UNROLL_TERMS), bit s of ``spheres`` set where row s is a sphere;
    ValueError for anything else."""
    key = (int(terms), int(spheres))
    if not 1 <= key[0] <= UNROLL_TERMS:
        raise ValueError(f"terms must be in 1..{UNROLL_TERMS}, got {terms}")
    if not 0 <= key[1] < (1 << key[0]):
        raise ValueError(f"spheres must be a mask of {key[0]} bits, got {spheres}")
    return key, [bin(((1 << s) - 1) & ~key[1]).count("1") for s in range(key[0])]


def combine_pairs_kernel(terms: int, spheres: int):
    """The last pass for ``terms`` obstacles (1..UNROLL_TERMS), bit s of ``spheres`` set where
    row s is a sphere (its term in closed form here; the others are the pair array's rows in
    row order). One small module per (terms, spheres), compiled on first use."""
    key, slot = combine_slots(terms, spheres)
    if key in _COMBINE_PAIRS:
        return _COMBINE_PAIRS[key]
    n, mask = key
    combine_n = _static_combine(n)

    @wp.kernel(module="unique", module_options=OPTIONS)
    def combine_pairs(
        points: wp.array(dtype=wp.vec3),
        tab: obstacle_table,
        prm: FieldParams,
        pair_terms: wp.array2d(dtype=wp.vec4),
        bad: wp.array(dtype=wp.int32),
        v_out: wp.array(dtype=wp.vec3),
        bad_out: wp.array(dtype=wp.int32),
    ):
        """v_d (m/s) at point i from its pair terms; bad_out: the point's solves that did not
        converge (cold_pairs's count). Every access in the points' order."""
        i = wp.tid()
        p = points[i]
        vt = target_velocity(p, wp.length(prm.goal - p), prm)
        vx = vec_terms()
        vy = vec_terms()
        vz = vec_terms()
        ve = vec_terms()
        for s in range(wp.static(n)):
            t = wp.vec4()
            if wp.static((mask >> s) & 1 == 1):
                o = table_obstacle(tab, s)
                t = afm_term(o, closest_sphere(o, p), vt, prm)
            else:
                t = pair_terms[wp.static(slot[s]), i]
            vx[s] = t[0]
            vy[s] = t[1]
            vz[s] = t[2]
            ve[s] = t[3]
        v_out[i] = combine_n(vx, vy, vz, ve, wp.vec4(0.0, 0.0, 0.0, 0.0))
        bad_out[i] = bad[i]

    _COMBINE_PAIRS[key] = combine_pairs
    return combine_pairs
