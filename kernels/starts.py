"""Start tables: the closest point of an obstacle tabulated on a grid, as Gauss-Newton's start.

A cold distance solve samples the surface in both charts and runs Gauss-Newton from the best
samples (kernels/geometry.py closest_general, closest_revolution): most of the "afm" field's
work. A start table holds, for one obstacle, the cold answer Q* at the nodes of a grid over a
box (a scene's bounds); a point inside a cell whose corners agree starts Gauss-Newton from the
trilinear blend of their Q* (start_params turns it into a chart and parameters), one short
solve, and falls back to the cold solve where that does not converge (closest_from's warm
path). Cells whose corners disagree (across the medial axis, where the closest point jumps)
or hold a solve that did not converge are marked and always solved cold.

The grid is uniform in ξ = asinh(x / L) per axis (x local, L the obstacle's largest semi-axis):
cells about as wide as L·dξ near the obstacle and growing with the distance |x|·dξ, as the
closest point varies on the scale of the distance.
"""

import warp as wp

from .geometry import (
    CUSP_RIM,
    Closest,
    Superquadric,
    closest_from,
    closest_point,
    closest_warm,
    grad_gamma,
    load_obstacle,
    obstacle_row,
    start_params,
    STATUS_CONVERGED,
    STATUS_NOT_CONVERGED,
)
from .options import PLAIN

wp.set_module_options(PLAIN)

START_SPREAD = 2.0  # a cell is smooth where its corners' Q* lie within this × its diagonal of corner 0's
INSIDE_TURN = 0.75  # cos of the widest angle (~41°) between corner normals in a smooth cell with a corner inside
KIND_RIM = 1.0e-5  # |ζ| of Q* within this of 0 (1): an answer on a cone's rim (apex)
GRID_COLUMNS = 10  # ξ of node 0 (3), 1/dξ (3), dξ (3), L (m)
grid_row = wp.types.vector(length=GRID_COLUMNS, dtype=float)
corner_normals = wp.types.matrix(shape=(8, 3), dtype=float)


@wp.struct
class StartTable:
    """Start tables of a scene's obstacles on one device (n = 0: none)."""

    nodes: wp.array(dtype=wp.vec4)  # (slot, node): Q* (local, m); w = 1 where the cell with this lower corner is smooth
    grid: wp.array(dtype=grid_row)  # per slot
    slot: wp.array(dtype=wp.int32)  # per obstacle: its slot, -1 for none
    n: int  # nodes per axis


@wp.func
def asinh(x: float) -> float:
    """asinh(x), odd, without cancellation for negative x."""
    ax = wp.abs(x)
    y = wp.log(ax + wp.sqrt(ax * ax + 1.0))
    if x < 0.0:
        return -y
    return y


@wp.func
def node_point(g: grid_row, n: int, node: int) -> wp.vec3:
    """Local position (m) of a node of a slot's grid."""
    ix = node % n
    iy = (node // n) % n
    iz = node // (n * n)
    xs = wp.vec3(g[0] + float(ix) * g[6], g[1] + float(iy) * g[7], g[2] + float(iz) * g[8])
    L = g[9]
    return wp.vec3(L * wp.sinh(xs[0]), L * wp.sinh(xs[1]), L * wp.sinh(xs[2]))


@wp.kernel
def solve_nodes(
    rows: wp.array(dtype=obstacle_row),
    obstacle: wp.array(dtype=wp.int32),
    grid: wp.array(dtype=grid_row),
    n: int,
    raw: wp.array2d(dtype=wp.vec4),
):
    """Cold closest point of every node of every slot: raw[s, node] = (Q* local, 1 converged
    outside, 2 converged inside, 0 not converged)."""
    s, node = wp.tid()
    o = load_obstacle(rows, obstacle[s])
    x = node_point(grid[s], n, node)
    c = closest_point(o, o.center + x)
    ok = float(0.0)
    if c.status == STATUS_CONVERGED:
        ok = wp.where(c.sdist < 0.0, 2.0, 1.0)
    q = c.q - o.center
    raw[s, node] = wp.vec4(q[0], q[1], q[2], ok)


@wp.func
def answer_kind(o: Superquadric, q: wp.vec3) -> int:
    """Kind of an answer Q* (local) of a cone (f < 1) or a tapered shape: 0 on its rim or
    crease ζ = 0, 1 at a cone's apex, 2 above the crease, 3 below; 0 for other shapes (one
    kind). These have local minima of each kind side by side (the crease is a cusp or a
    waist), and Gauss-Newton started near one kind can end on another."""
    cone = o.exps[2] < 1.0
    if not (cone or o.taper != 0.0):
        return 0
    za = wp.abs(q[2]) * o.inv_axes[2]
    if za <= KIND_RIM:
        return 0
    if cone and za >= 1.0 - KIND_RIM:
        return 1
    if q[2] > 0.0:
        return 2
    return 3


@wp.kernel
def mark_cells(
    rows: wp.array(dtype=obstacle_row),
    obstacle: wp.array(dtype=wp.int32),
    raw: wp.array2d(dtype=wp.vec4),
    grid: wp.array(dtype=grid_row),
    n: int,
    nodes: wp.array(dtype=wp.vec4),
):
    """nodes[s·n³ + node] = (Q* of the node, flag of the cell with this lower corner: 0 cold,
    1 smooth, 2 smooth with answers of more than one kind at its corners)."""
    s, node = wp.tid()
    o = load_obstacle(rows, obstacle[s])
    c0 = raw[s, node]
    ix = node % n
    iy = (node // n) % n
    iz = node // (n * n)
    smooth = float(0.0)
    if ix < n - 1 and iy < n - 1 and iz < n - 1 and c0[3] > 0.0:
        q0 = wp.vec3(c0[0], c0[1], c0[2])
        diag = wp.length(node_point(grid[s], n, node + 1 + n + n * n) - node_point(grid[s], n, node))
        # every corner converged; corners with answers of one kind within START_SPREAD × the
        # diagonal of each other (a jump within a kind: the medial axis, solved cold; outside a
        # convex shape Q* moves no farther than the point, inside without bound); with a corner
        # inside, also the corners' normals at Q* within acos(INSIDE_TURN) of each other (across
        # an inner medial surface they turn: an ellipsoid's two sides seen from near its centre,
        # a cylinder's cap and side, nearer each other than START_SPREAD diagonals)
        kinds = int(0)
        spread = float(0.0)
        turn = float(1.0)
        normals = corner_normals()
        inside = False
        ok = True
        for j in range(8):
            cj = raw[s, node + (j & 1) + ((j >> 1) & 1) * n + ((j >> 2) & 1) * n * n]
            qj = wp.vec3(cj[0], cj[1], cj[2])
            kj = answer_kind(o, qj)
            nj = wp.normalize(grad_gamma(o, o.center + qj))
            normals[j] = nj
            kinds = kinds | (1 << kj)
            if cj[3] == 0.0:
                ok = False
            if cj[3] > 1.5:
                inside = True
            for i in range(j):
                ci = raw[s, node + (i & 1) + ((i >> 1) & 1) * n + ((i >> 2) & 1) * n * n]
                qi = wp.vec3(ci[0], ci[1], ci[2])
                if answer_kind(o, qi) == kj:
                    spread = wp.max(spread, wp.length(qj - qi))
                turn = wp.min(turn, wp.dot(nj, normals[i]))
        if inside and not turn >= INSIDE_TURN:
            ok = False
        if ok and spread <= START_SPREAD * diag:
            smooth = 1.0
            if kinds != (1 << answer_kind(o, q0)):
                smooth = 2.0
    nodes[s * n * n * n + node] = wp.vec4(c0[0], c0[1], c0[2], smooth)


@wp.func
def cell_coord(g: grid_row, a: int, x: float, n: int) -> float:
    """Grid coordinate of local x (m) along axis a; -1 outside the grid (or NaN)."""
    f = (asinh(x / g[9]) - g[a]) * g[3 + a]
    if f >= 0.0 and f < float(n - 1):
        return f
    return -1.0


@wp.func
def start_cell(st: StartTable, k: int, x: wp.vec3):
    """The cell of obstacle k's table holding local x (m): index of its lower corner, the
    fractions of x in it, its flag (0 where k has no table, x is outside or the cell is cold;
    1 smooth; 2 smooth with answers of more than one kind at its corners)."""
    fr = wp.vec3(0.0, 0.0, 0.0)
    if st.n == 0:
        return int(0), fr, float(0.0)
    s = int(st.slot[k])
    if s < 0:
        return int(0), fr, float(0.0)
    g = st.grid[s]
    n = st.n
    fx = cell_coord(g, 0, x[0], n)
    fy = cell_coord(g, 1, x[1], n)
    fz = cell_coord(g, 2, x[2], n)
    if fx < 0.0 or fy < 0.0 or fz < 0.0:
        return int(0), fr, float(0.0)
    ix = wp.min(int(fx), n - 2)
    iy = wp.min(int(fy), n - 2)
    iz = wp.min(int(fz), n - 2)
    base = s * n * n * n + (iz * n + iy) * n + ix
    fr = wp.vec3(fx - float(ix), fy - float(iy), fz - float(iz))
    return base, fr, st.nodes[base][3]


@wp.func
def corner(st: StartTable, base: int, j: int) -> wp.vec3:
    """Q* (local, m) at corner j (bits x, y, z) of the cell with lower corner base."""
    n = st.n
    c = st.nodes[base + (j & 1) + ((j >> 1) & 1) * n + ((j >> 2) & 1) * n * n]
    return wp.vec3(c[0], c[1], c[2])


@wp.func
def blend(st: StartTable, base: int, fr: wp.vec3) -> wp.vec3:
    """Trilinear blend of the cell's corner Q* at the fractions fr."""
    a0 = wp.lerp(wp.lerp(corner(st, base, 0), corner(st, base, 1), fr[0]), wp.lerp(corner(st, base, 2), corner(st, base, 3), fr[0]), fr[1])
    a1 = wp.lerp(wp.lerp(corner(st, base, 4), corner(st, base, 5), fr[0]), wp.lerp(corner(st, base, 6), corner(st, base, 7), fr[0]), fr[1])
    return wp.lerp(a0, a1, fr[2])


@wp.func
def kind_blend(st: StartTable, base: int, fr: wp.vec3, o: Superquadric, kind: int, fallback: wp.vec3) -> wp.vec3:
    """Trilinear blend of the cell's corner Q* of one kind of answer alone (the weights
    renormalised; ``fallback`` where theirs vanish)."""
    acc = wp.vec3(0.0, 0.0, 0.0)
    ws = float(0.0)
    for j in range(8):
        c = corner(st, base, j)
        if answer_kind(o, c) == kind:
            w = wp.where((j & 1) == 1, fr[0], 1.0 - fr[0]) * wp.where(((j >> 1) & 1) == 1, fr[1], 1.0 - fr[1])
            w = w * wp.where(((j >> 2) & 1) == 1, fr[2], 1.0 - fr[2])
            acc = acc + c * w
            ws = ws + w
    if ws < 1.0e-6:
        return fallback
    return acc / ws


CHART_MIXED = wp.constant(-2)  # smooth_start, started(single=True): a cell of mixed answers


@wp.func
def smooth_start(o: Superquadric, p: wp.vec3, st: StartTable, k: int):
    """(u, t, chart) of the start obstacle k's table gives world point p where p's cell is
    smooth with one kind of answer (the blend of its corners, start_params); chart
    CHART_MIXED in a cell of mixed answers, -1 where there is no start."""
    base, fr, flag = start_cell(st, k, p - o.center)
    if flag > 0.5 and flag < 1.5:
        return start_params(o, blend(st, base, fr))
    chart = int(-1)
    if flag > 1.5:
        chart = CHART_MIXED
    return 0.0, 0.0, chart


def started(solve, lean: bool, single: bool = False):
    """closest_started around the solver ``solve(o, xw, u, t, chart) -> Closest``; with lean =
    True (a warm solver) the status is not converged where a solve did not converge or the
    point has no start; with single = True (lean) also in a cell of mixed answers, where it
    makes no solve and returns chart CHART_MIXED (one solver call site). closest_started_warm
    is started(closest_warm, True); kernels/pairs.py builds one per kind of obstacle."""

    @wp.func
    def closest_started(o: Superquadric, p: wp.vec3, st: StartTable, k: int) -> Closest:
        """Closest point of obstacle k to world point p: from its start table where it has one
        (a short warm solve from the blend of the cell's corners, cold where that does not
        converge; in a cell of mixed answers once more from a corner of each other kind, the
        nearest answer kept), else cold. One solver call site (a loop over the starts). Lean,
        in a cell of mixed answers: one solve per kind of answer at its corners, from the
        blend of those corners alone."""
        if wp.static(single):
            u0, t0, chart0 = smooth_start(o, p, st, k)
            if chart0 >= 0:
                return wp.static(solve)(o, p, u0, t0, chart0)
            miss0 = Closest()
            miss0.status = STATUS_NOT_CONVERGED
            miss0.chart = chart0  # CHART_MIXED: not solved, a cell of mixed answers
            return miss0
        base, fr, flag = start_cell(st, k, p - o.center)
        # the starts, in the order they are solved: the blend of the cell's corners (the cold
        # start where there is no cell), then, in a cell of mixed answers, the first corner of
        # each kind of answer not yet seen (corner order; lean: the blend of that kind's
        # corners). Listed before any solve, so that the threads of a GPU warp take their
        # k-th solves together (one solver pass per start, not one per corner).
        lead = int(1)  # 1: the first start is the blend (or cold)
        qb = wp.vec3(0.0, 0.0, 0.0)
        seen = int(0)
        if wp.static(lean) and flag > 1.5:
            # lean, in a cell of mixed answers: the blend of every corner can mix the kinds
            # (Table 1's elliptic cone: far above it, the blend of rim and sheet answers
            # stalls); one solve per kind, from the blend of that kind's corners
            lead = 0
        elif flag > 0.0:
            qb = blend(st, base, fr)
            seen = 1 << answer_kind(o, qb)
        extra = int(0)  # starts at corners
        corners = int(0)  # their corners j, 3 bits each
        if flag > 1.5:
            for j in range(8):
                kind = answer_kind(o, corner(st, base, j))
                if ((seen >> kind) & 1) == 0:
                    seen = seen | (1 << kind)
                    corners = corners | (j << (3 * extra))
                    extra = extra + 1
        best = Closest()
        miss = int(0)
        crease = int(0)  # lean: a cone's solve that did not converge, stopped on its crease
        for m in range(lead + extra):
            q = qb
            if m >= lead:
                q = corner(st, base, (corners >> (3 * (m - lead))) & 7)
                if wp.static(lean):
                    q = kind_blend(st, base, fr, o, answer_kind(o, q), q)
            u = float(0.0)
            t = float(0.0)
            chart = int(-1)
            if flag > 0.0:
                u, t, chart = start_params(o, q)
            c = wp.static(solve)(o, p, u, t, chart)
            if c.status != STATUS_CONVERGED:
                if o.exps[2] < 1.0 and wp.abs(c.q[2] - o.center[2]) * o.inv_axes[2] <= CUSP_RIM:
                    crease = 1
                else:
                    miss = 1
            if m == 0 or c.dist < best.dist:
                best = c
        if wp.static(lean):
            # a sheet solve that ran down onto a cone's crease ζ = 0 and stopped there
            # unconverged (chart S stops a guard short of it; the edge minimum fails the
            # tangent test) found no minimum of its own: it adds nothing where the rim's own
            # solve converged, nearer (the cold solve would take that rim answer too)
            rim = best.status == STATUS_CONVERGED and answer_kind(o, best.q - o.center) == 0
            if miss == 1 or (crease == 1 and not rim):
                best.status = STATUS_NOT_CONVERGED
        return best

    return closest_started


closest_started = started(closest_from, False)
closest_started_warm = started(closest_warm, True)


@wp.kernel
def find_closest(
    points: wp.array(dtype=wp.vec3),
    rows: wp.array(dtype=obstacle_row),
    st: StartTable,
    q_out: wp.array2d(dtype=wp.vec3),
    dist_out: wp.array2d(dtype=float),
    signed_out: wp.array2d(dtype=float),
    normal_out: wp.array2d(dtype=wp.vec3),
    fu_out: wp.array2d(dtype=wp.vec3),
    status_out: wp.array2d(dtype=wp.int32),
):
    """Closest point, distance, normal, tangent and status for every (point, obstacle), the
    solves started from the tables ``st`` (n = 0: every solve cold)."""
    i, k = wp.tid()
    o = load_obstacle(rows, k)
    c = closest_started(o, points[i], st, k)
    q_out[i, k] = c.q
    dist_out[i, k] = c.dist
    signed_out[i, k] = c.sdist
    normal_out[i, k] = c.normal
    fu_out[i, k] = c.fu
    status_out[i, k] = c.status
