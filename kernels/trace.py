"""The batched streamline tracer: one thread per seed, the whole path inside one launch.

A path is the streamline ξ_{k+1} = ξ_k + Δξ_k of the disturbed flow v_d (the paper's
recursive integration), by explicit Euler or classical RK4. Step control: a step whose end
point lies inside a safety shell (clearance ≤ CLEARANCE_MARGIN) is, with projection on,
first moved out along the violated shell's normal to clearance 2·CLEARANCE_MARGIN (the
path slides along the shell; at creases where shells of overlapping obstacles meet, the
weighted flow points into both, and alternating projections follow the crease); failing
that, the step is halved, up to MAX_HALVINGS times; if it still ends inside, the path stops
with status COLLIDED and the last accepted point outside. Every accepted point therefore has clearance
> CLEARANCE_MARGIN (m) by the kernel's own distance. For "ifds" (whose terms need no
distance), a step solves the distance to an obstacle only where its lower bound (bounding
box or ball, kernels/field.py distance_bound) is below both the clearance found so far at
that point and the path's least clearance so far: the path's min clearance stays exact and
far obstacles cost no solve. Lengths in m, times in s.
"""

import warp as wp

wp.set_module_options({"enable_backward": False})  # no adjoints: forward-only kernels compile faster

from .field import CLEARANCE_NONE, FieldParams, sample_field, warm_usable
from .geometry import closest_point, load_obstacle
from .mesh import MESH_COL_LENGTH, MESH_COL_SIGN, mesh_closest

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
COLD_EVERY = 8  # distance solves restart cold every this many steps (warm on ellipsoids otherwise)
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


_KERNELS = {}  # integrator -> kernel


def trace_kernel(integrator: int):
    """The tracer compiled for one integrator (INTEGRATOR_EULER or INTEGRATOR_RK4), each in its
    own module, compiled on first use: Euler's kernel holds no RK4 stages (fewer inlined field
    evaluations, less local memory per GPU thread)."""
    if integrator not in (INTEGRATOR_EULER, INTEGRATOR_RK4):
        raise ValueError(f"integrator must be {INTEGRATOR_EULER} (Euler) or {INTEGRATOR_RK4} (RK4), got {integrator}")
    if integrator not in _KERNELS:
        _KERNELS[integrator] = _make_trace_kernel(integrator == INTEGRATOR_RK4)
    return _KERNELS[integrator]


def _make_trace_kernel(rk4: bool):
    @wp.kernel(enable_backward=False, module="unique")
    def trace_paths(
        seeds: wp.array(dtype=wp.vec3),
        rows: wp.array2d(dtype=float),
        count: int,
        meshes: wp.array(dtype=wp.uint64),
        mesh_rows: wp.array2d(dtype=float),
        mesh_count: int,
        prms: wp.array(dtype=FieldParams),
        param_of_seed: wp.array(dtype=wp.int32),
        tp: TraceParams,
        terms: wp.array2d(dtype=wp.vec4),
        warm: wp.array2d(dtype=wp.vec3),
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
        obstacle involved (COLLIDED) or -1, the least clearance along the path (m) and the number of distance
        solves that did not converge.
        """
        i = wp.tid()
        prm = prms[param_of_seed[i]]
        x = seeds[i]
        path[i, 0] = x
        times[i, 0] = 0.0
        n = int(1)
        t = float(0.0)
        status = STATUS_MAX_STEPS
        info = int(-1)
        if warm_usable(warm, i, count):
            for k in range(count):
                warm[i, k] = wp.vec3(0.0, 0.0, -1.0)
        s = sample_field(x, rows, count, meshes, mesh_rows, mesh_count, prm, terms, i, warm, 1, 1, CLEARANCE_NONE)
        bad = s.bad
        projected = int(0)
        min_clear = s.clearance
        if not inside_bounds(x, tp):
            status = STATUS_OUT_OF_BOUNDS
        elif s.clearance <= CLEARANCE_MARGIN:
            status = STATUS_COLLIDED
            info = s.nearest
        elif not finite3(s.v):
            status = STATUS_NON_FINITE
        else:
            v0 = s.v
            window_start = wp.length(x - prm.goal)
            for step in range(tp.max_steps):
                dg = wp.length(x - prm.goal)
                if dg <= tp.goal_tolerance:
                    t = t + dg / wp.max(wp.length(v0), 1.0e-12)
                    x = prm.goal
                    path[i, n] = x
                    times[i, n] = t
                    n = n + 1
                    status = STATUS_REACHED
                    break
                h = tp.dt
                accepted = int(0)
                xn = x
                sn = s
                use = int(1)
                if (step + 1) % COLD_EVERY == 0:
                    use = 0
                use_end = use  # Euler: the end point's sample is the step's first
                if wp.static(rk4):
                    use_end = 1  # RK4: the stages came first (k2 restarts cold)
                for j in range(MAX_HALVINGS + 1):
                    if wp.static(rk4):
                        k2 = sample_field(x + v0 * (0.5 * h), rows, count, meshes, mesh_rows, mesh_count, prm, terms, i, warm, use, 0, CLEARANCE_NONE).v
                        k3 = sample_field(x + k2 * (0.5 * h), rows, count, meshes, mesh_rows, mesh_count, prm, terms, i, warm, 1, 0, CLEARANCE_NONE).v
                        k4 = sample_field(x + k3 * h, rows, count, meshes, mesh_rows, mesh_count, prm, terms, i, warm, 1, 0, CLEARANCE_NONE).v
                        xn = x + (v0 + k2 * 2.0 + k3 * 2.0 + k4) * (h / 6.0)
                    else:
                        xn = x + v0 * h
                    if not finite3(xn):
                        accepted = -1
                        break
                    sn = sample_field(xn, rows, count, meshes, mesh_rows, mesh_count, prm, terms, i, warm, use_end, 1, min_clear)
                    bad = bad + sn.bad
                    if tp.projection == 1:
                        # shell projection: move the end point out along the violated shell's
                        # normal to clearance 2·margin (alternating over shells at creases)
                        for m in range(PROJECTIONS):
                            if sn.clearance > CLEARANCE_MARGIN or sn.nearest < 0:
                                break
                            nrm = wp.vec3(0.0, 0.0, 0.0)
                            sd = float(0.0)
                            if sn.nearest < count:
                                c = closest_point(load_obstacle(rows, sn.nearest), xn)
                                nrm = c.normal
                                sd = c.sdist
                            else:
                                jm = sn.nearest - count
                                mc = mesh_closest(meshes[jm], mesh_rows[jm, MESH_COL_LENGTH], int(mesh_rows[jm, MESH_COL_SIGN]), xn)
                                nrm = mc.normal
                                sd = mc.sdist
                            xn = xn + nrm * (2.0 * CLEARANCE_MARGIN - (sd - prm.d0))
                            sn = sample_field(xn, rows, count, meshes, mesh_rows, mesh_count, prm, terms, i, warm, -1, 1, min_clear)
                            if sn.clearance > CLEARANCE_MARGIN:
                                projected = projected + 1
                    if sn.clearance > CLEARANCE_MARGIN:
                        accepted = 1
                        break
                    info = sn.nearest
                    h = h * 0.5
                if accepted == -1 or not finite3(sn.v):
                    status = STATUS_NON_FINITE
                    break
                if accepted == 0:
                    status = STATUS_COLLIDED
                    break
                if not inside_bounds(xn, tp):
                    status = STATUS_OUT_OF_BOUNDS
                    break
                info = int(-1)
                # reached within the step: the segment passes within goal_tolerance of the goal
                seg = xn - x
                ls = wp.dot(seg, seg)
                f = float(1.0)
                if ls > 0.0:
                    f = wp.clamp(wp.dot(prm.goal - x, seg) / ls, 0.0, 1.0)
                if wp.length(x + seg * f - prm.goal) <= tp.goal_tolerance:
                    t = t + h * f
                    path[i, n] = prm.goal
                    times[i, n] = t
                    n = n + 1
                    status = STATUS_REACHED
                    break
                x = xn
                s = sn
                v0 = sn.v
                t = t + h
                path[i, n] = x
                times[i, n] = t
                n = n + 1
                min_clear = wp.min(min_clear, sn.clearance)
                if (step + 1) % tp.stall_window == 0:
                    dgn = wp.length(x - prm.goal)
                    if window_start - dgn < tp.stall_progress:
                        status = STATUS_STALLED
                        break
                    window_start = dgn
        n_out[i] = n
        status_out[i] = status
        info_out[i] = info
        clearance_out[i] = min_clear
        bad_out[i] = bad
        projected_out[i] = projected

    return trace_paths
