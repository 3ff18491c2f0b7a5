"""The field kernels against the float64 reference, and the paper's properties."""

import numpy as np
import pytest

import afm
from afm import generate
from afm import reference as ref
from afm.scene import Obstacle, Planner, Scene, UAV

KW = dict(speed=1.0, d0=0.5, rho0=1.0, sigma0=1.0, lambda0=0.2, theta=0.3)


def scene_of(obstacles, goal=(45.0, 40.0, 3.0), d0=0.5, **planner):
    pl = Planner(**{"lambda0": 0.2, "theta": 0.3, **planner})
    return Scene((-4.0, -4.0, 0.5), goal, tuple(obstacles), ((-50, -50, -50), (100, 100, 100)), UAV(1.0, d0), pl)


def ref_velocity(sc, pts, form):
    pl = sc.planner
    return ref.velocity(pts, sc.obstacle_rows, np.asarray(sc.goal), formulation=form, speed=sc.uav.speed,
                        d0=sc.uav.safety_radius, rho0=pl.rho0, sigma0=pl.sigma0, lambda0=pl.lambda0, theta=pl.theta)


@pytest.mark.parametrize("formulation", ["afm", "ifds"])
def test_field_matches_reference_in_random_scenes(device, rng, formulation):
    errs = []
    for j, k in enumerate((1, 4, 12, 30, 50)):
        # ρ0 = σ0 = 1 (the paper's), then ρ0 ≠ σ0 drawn afresh
        rho0, sigma0 = (1.0, 1.0) if j % 2 == 0 else rng.uniform(0.5, 2.0, size=2)
        sc = generate.random_scene(rng, k, planner=Planner(lambda0=0.2, theta=0.3, rho0=rho0, sigma0=sigma0))
        pts = rng.uniform([-5, -5, -2], [45, 45, 12], size=(40, 3))
        got = afm.Field(sc, device=device, formulation=formulation).evaluate(pts)
        want = ref_velocity(sc, pts, formulation)
        # smooth where the reference changes little under 1 mm moves along each axis both ways
        # (not at shells, cusps, λ kinks or closest-point switches: one random move missed a
        # switch 0.5 mm away in some draws), and outside every shell
        lip = np.zeros(len(pts))
        for step in np.vstack([np.eye(3), -np.eye(3)]) * 1e-3:
            moved = ref_velocity(sc, pts + step, formulation)
            lip = np.maximum(lip, np.linalg.norm(moved - want, axis=1) / 1e-3)
        eta, _ = ref.obstacle_terms(pts, sc.obstacle_rows, np.asarray(sc.goal), formulation="afm", **{**KW, "lambda0": 0.2})
        smooth = (lip < 5.0) & (eta.min(axis=1) > 0.0)
        err = np.linalg.norm(got.velocity - want, axis=1) / sc.uav.speed
        assert np.isfinite(got.velocity).all()
        errs.append(err[smooth])
    errs = np.concatenate(errs)
    assert errs.size >= 0.7 * 5 * 40
    # float32 against float64: 1e-4 of C at 98 % of the smooth points (~180: a 99th percentile
    # was the second-worst point, 1.2e-4 in one draw with 3 above); rare points reach a few
    # 1e-4 (the D*^ρ and Γ^(1/ρ) powers amplify the last bits of D* and Γ)
    assert np.mean(errs <= 1e-4) >= 0.98, (np.mean(errs <= 1e-4), np.sort(errs)[-5:])
    assert errs.max() <= 1e-3, errs.max()


def test_unrolled_ifds_kernel(device, rng):
    """The "ifds" kernel compiled for a fixed number of terms (the CUDA default) against the
    float64 reference and against the run-time-loop kernel, whole and culled."""
    errs = []
    for k, m in ((1, 0), (5, 0), (8, 0), (16, 0), (40, 8), (40, 16)):
        sc = generate.random_scene(rng, k, planner=Planner(lambda0=0.2, theta=0.3, nearest=m))
        if k == 5:  # a tapered ellipsoid (exponents 1): not one of the ellipsoids compiled apart
            sc = sc.replace(obstacles=sc.obstacles[:4] + (Obstacle.superquadric((20, 20, 0), (3, 2, 4), (1, 1, 1), 0.5),))
        rows = sc.obstacle_rows
        ellipsoids = int(sum(1 << j for j in range(k) if np.all(rows[j, 6:9] == 1.0) and rows[j, 9] == 0.0))
        pts = rng.uniform([-5, -5, -2], [45, 45, 12], size=(200, 3))
        unrolled = afm.Field(sc, device=device, formulation="ifds", unroll=True)
        loop = afm.Field(sc, device=device, formulation="ifds", unroll=False)
        assert unrolled.local is not loop.local
        # the default: unrolled for up to UNROLL_MAX_TERMS obstacles without culling
        default = afm.Field(sc, device=device, formulation="ifds").local
        small = m == 0 and k <= afm.field.UNROLL_MAX_TERMS
        assert default is (unrolled.local if small else loop.local), (device, k, m)
        if m == 0:
            # the ellipsoid rows (a mask) compiled without the general exponent code
            assert unrolled.local is afm.kernels.field.ifds_unrolled_kernel(k, False, ellipsoids)
        got = unrolled.evaluate(pts).velocity
        assert np.abs(got - loop.evaluate(pts).velocity).max() <= 1e-5 * sc.uav.speed
        if m == 0:
            want = ref_velocity(sc, pts, "ifds")
            eta, _ = ref.obstacle_terms(pts, sc.obstacle_rows, np.asarray(sc.goal), formulation="afm", **KW)
            ok = eta.min(axis=1) > 0.0
            errs.append(np.linalg.norm(got - want, axis=1)[ok] / sc.uav.speed)
    errs = np.concatenate(errs)
    assert errs.size >= 300 and np.quantile(errs, 0.99) <= 1e-4 and errs.max() <= 1e-3, (np.quantile(errs, 0.99), errs.max())


def shell_points(o: Obstacle, rng, n, d0):
    """Points at distance d0 outside the surface, with their outward normals (float64)."""
    row = o.row()
    q = ref.surface_point(row, rng.uniform(-np.pi, np.pi, n), rng.uniform(-0.9, 0.9, n), "S")
    nrm = ref.grad_gamma(q, row)
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    return q + d0 * nrm, nrm


@pytest.mark.parametrize("shape", ["sphere", "ellipsoid", "cylinder", "truncated_cone"])
def test_no_penetration_on_the_safety_surface(device, rng, shape):
    o = {
        "sphere": Obstacle.sphere((10.0, 8.0, 0.0), 4.0),
        "ellipsoid": Obstacle.ellipsoid((10.0, 8.0, 0.0), (5.0, 3.0, 4.0)),
        "cylinder": Obstacle.cylinder((10.0, 8.0, 0.0), 3.0, 6.0, f=4.0),
        "truncated_cone": Obstacle.truncated_cone((10.0, 8.0, 0.0), 4.0, 2.5, 6.0, f=4.0),
    }[shape]
    far = Obstacle.sphere((35.0, 30.0, 0.0), 3.0)  # a second obstacle: the weights must keep it
    for d0 in (0.5, 1.5):
        sc = scene_of([o, far], d0=d0)
        pts, nrm = shell_points(o, rng, 200, d0)
        v = afm.Field(sc, device=device, formulation="afm").evaluate(pts).velocity
        vn = np.sum(v * nrm, axis=1)
        assert np.abs(vn).max() < 2e-3, np.abs(vn).max()  # vs |v_T| = 1: zero to float32 round-off
    # ifds: on Γ = 1 the flow is tangent to the surface
    sc = scene_of([o, far])
    row = o.row()
    q = ref.surface_point(row, rng.uniform(-np.pi, np.pi, 200), rng.uniform(-0.9, 0.9, 200), "S")
    g = ref.grad_gamma(q, row)
    v = afm.Field(sc, device=device, formulation="ifds").evaluate(q).velocity
    cos = np.sum(v * g, axis=1) / np.linalg.norm(g, axis=1)
    assert np.abs(cos).max() < 2e-3


def test_target_component_nonnegative_outside(device, rng):
    """§3.2: v_Tᵀ v_d ≥ 0 outside every shell, for "afm" with D0 ≥ 1 m (docs/method.md §4)."""
    for _ in range(4):
        sc = generate.random_scene(rng, 10, uav=UAV(1.0, 1.0), planner=Planner(lambda0=0.1))
        pts = rng.uniform([-5, -5, 0], [45, 45, 12], size=(400, 3))
        eta, _ = ref.obstacle_terms(pts, sc.obstacle_rows, np.asarray(sc.goal), formulation="afm", **{**KW, "d0": 1.0})
        out = eta.min(axis=1) > 1e-3
        v = afm.Field(sc, device=device, formulation="afm").evaluate(pts[out]).velocity
        vt = pts[out] - np.asarray(sc.goal)
        vt = -vt / np.linalg.norm(vt, axis=1, keepdims=True)
        assert (np.sum(vt * v, axis=1) >= -1e-5).all()


@pytest.mark.parametrize("formulation", ["afm", "ifds"])
def test_far_field_is_the_target_flow(device, rng, formulation):
    """v_d → v_T far from every obstacle: ~1/D^ρ0 for "afm", ~Γ^(-1/(e σ0)) for "ifds"."""
    sc = generate.random_scene(rng, 8)
    d = rng.normal(size=(200, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    dev = []
    for r in (1e3, 1e4, 1e5):
        pts = np.asarray(sc.goal) + r * d
        v = afm.Field(sc, device=device, formulation=formulation).evaluate(pts).velocity
        dev.append(np.linalg.norm(v + d, axis=1).max())  # v_T = -d at these points (C = 1)
    assert dev[2] < dev[1] < dev[0]
    assert dev[2] < 2e-3 and dev[2] < dev[0] / 10


@pytest.mark.parametrize("formulation", ["afm", "ifds"])
def test_singular_places_are_finite(device, formulation):
    sph = Obstacle.sphere((10.0, 10.0, 0.0), 4.0)
    cone = Obstacle.cone((25.0, 10.0, 0.0), (3.0, 3.0, 6.0), f=0.3)
    cyl = Obstacle.cylinder((10.0, 25.0, 0.0), 3.0, 6.0)
    sc = scene_of([sph, cone, cyl], goal=(40.0, 40.0, 3.0))
    pts = np.array([
        [10.0, 10.0, 0.0],   # a centre
        [14.0, 10.0, 0.0],   # on a surface
        [10.0, 10.0, 4.0],   # a pole
        [10.0, 10.0, 9.0],   # straight above an obstacle (t = 0)
        [25.0, 10.0, 3.0],   # on a cone's axis, inside
        [25.0, 10.0, 8.0],   # on a cone's axis, above its tip
        [25.0, 10.0, 0.0],   # a cone's base centre (ζ = 0)
        [28.0, 10.0, 0.0],   # a cone's cusp rim
        [10.0, 25.0, 6.0],   # a cylinder's cap centre
        [40.0, 40.0, 3.0],   # the goal
    ])
    v = afm.Field(sc, device=device, formulation=formulation).evaluate(pts).velocity
    assert np.isfinite(v).all()
    assert np.allclose(v[-1], 0.0)  # documented: the flow stops at the goal


def test_no_obstacles_gives_target_flow(device):
    sc = scene_of([])
    pts = np.array([[0.0, 0.0, 0.0], [10.0, -3.0, 2.0]])
    v = afm.velocity(sc, pts, device=device)
    vt = np.asarray(sc.goal) - pts
    assert np.allclose(v, vt / np.linalg.norm(vt, axis=1, keepdims=True), atol=1e-6)


def test_field_rejects_bad_input(table1):
    with pytest.raises(ValueError, match="formulation"):
        afm.Field(table1, formulation="potential")
    with pytest.raises(ValueError, match=r"shape \(N, 3\)"):
        afm.velocity(table1, np.zeros((3, 4)))
    with pytest.raises(ValueError, match="finite"):
        afm.velocity(table1, [[1.0, np.inf, 0.0]])
    with pytest.raises(ValueError, match="device"):
        afm.velocity(table1, [[1.0, 1.0, 1.0]], device="tpu")


def test_ten_million_points_in_one_launch(table1):
    """N = 10⁷ points, K = 7, "ifds", one launch on the CPU; spot-checked against the reference."""
    import warp as wp

    n = 10_000_000
    f = afm.Field(table1, device="cpu", formulation="ifds")
    assert f.chunk >= n  # evaluate() would also use a single chunk
    rng = np.random.default_rng(1)
    lo, hi = np.asarray(table1.bounds[0]), np.asarray(table1.bounds[1])
    pts = rng.uniform(lo, hi, size=(n, 3)).astype(np.float32)
    p = wp.array(pts, dtype=wp.vec3, device="cpu")
    v = wp.empty(n, dtype=wp.vec3, device="cpu")
    b = wp.empty(n, dtype=wp.int32, device="cpu")
    f.launch(p, v, b)  # a single wp.launch over all points
    out = v.numpy()
    assert np.isfinite(out).all()
    idx = rng.choice(n, 500, replace=False)
    want = ref_velocity(table1, pts[idx].astype(np.float64), "ifds")
    assert np.linalg.norm(out[idx] - want, axis=1).max() < 1e-3


def test_capped_clearance(device, rng):
    """sample_field's clearance with a cap (the tracer passes the path's least clearance):
    exact where below the cap, else a lower bound ≥ the cap. "Exact" against the kernel's own
    distances (afm.closest_points, the same solver cold): this tests which obstacles are
    solved; the solver's accuracy against the float64 reference is test_geometry's."""
    import warp as wp

    from afm.field import field_params
    from afm.kernels import field as kf
    from afm.mesh import mesh_arrays

    @wp.kernel(enable_backward=False, module="unique")
    def capped(points: wp.array(dtype=wp.vec3), rows: wp.array(dtype=kf.obstacle_row), count: int,
               meshes: wp.array(dtype=wp.uint64), mesh_rows: wp.array2d(dtype=float), prm: kf.FieldParams,
               terms: wp.array2d(dtype=wp.vec4), warm: wp.array2d(dtype=kf.warm_entry), caps: wp.array(dtype=float),
               use: int, out: wp.array(dtype=float), nearest: wp.array(dtype=wp.int32), bad: wp.array(dtype=wp.int32)):
        i = wp.tid()
        s = kf.sample_field(points[i], rows, count, meshes, mesh_rows, 0, prm, terms, i, warm, use, 1, caps[i], kf.StartTable())
        out[i] = s.clearance
        nearest[i] = s.nearest
        bad[i] = s.bad

    checked = [0, 0]
    for j in range(8):
        # half the scenes with a warm buffer holding each obstacle's solve at a point up to 1 m
        # away (as a traced path leaves them): its Lipschitz bound then skips solves too
        remembered = j % 2 == 1
        sc = generate.random_scene(rng, int(rng.integers(3, 12)), planner=Planner(formulation="ifds"))
        n = 400
        pts = rng.uniform([-5, -5, 0], [45, 45, 12], size=(n, 3))
        own = afm.closest_points(pts, sc, device=device)
        signed = own.signed.astype(np.float64)
        true = signed.min(axis=1) - sc.uav.safety_radius
        outside = (true > 0.05) & (own.status == 0).all(axis=1)
        caps = true * rng.uniform(0.3, 1.7, n)
        ids, mrows, _ = mesh_arrays((), device)
        one4 = wp.empty((1, 1), dtype=wp.vec4, device=device)
        warm = wp.empty((1, 1), dtype=kf.warm_entry, device=device)
        got = wp.empty(n, dtype=float, device=device)
        near = wp.empty(n, dtype=wp.int32, device=device)
        bad = wp.empty(n, dtype=wp.int32, device=device)
        rows = afm.field.obstacle_array(sc.obstacle_rows, device)

        def launch(p, cap, use, prm):
            wp.launch(capped, dim=n, inputs=[wp.array(p.astype(np.float32), dtype=wp.vec3, device=device), rows,
                                             len(sc.obstacles), ids, mrows, prm, one4, warm,
                                             wp.array(cap.astype(np.float32), dtype=float, device=device), use],
                      outputs=[got, near, bad], device=device)

        if remembered:
            warm = wp.zeros((n, len(sc.obstacles)), dtype=kf.warm_entry, device=device)
            step = rng.normal(size=(n, 3))
            step *= rng.uniform(0.0, 1.0, (n, 1)) / np.linalg.norm(step, axis=1, keepdims=True)
            # "afm" solves every obstacle and stores every solve
            launch(pts + step, np.full(n, 1e30), 0, field_params(sc, sc.replace(planner={"formulation": "afm"}).planner))
            assert (warm.numpy()[:, :, 7] == 1.0).mean() > 0.9
        launch(pts, caps, 0 if remembered else -1, field_params(sc))
        g, k = got.numpy().astype(np.float64), near.numpy()
        tol = 1e-5 + 1e-6 * np.abs(true)  # the same float32 solves; a GPU may round differently
        if device != "cpu":
            tol = 1e-3 + 1e-4 * np.abs(true)
        # where a distance solve reported no convergence, its value is only the best found
        outside &= bad.numpy() == 0
        below = outside & (true < caps)
        assert (np.abs(g - true)[below] <= tol[below]).all()
        part = np.sort(signed, axis=1)
        clear_cut = below & ((part[:, 1] - part[:, 0]) > 2 * tol) if part.shape[1] > 1 else below
        assert (k[clear_cut] == np.argmin(signed, axis=1)[clear_cut]).all()
        above = outside & (true >= caps)
        assert (g[above] <= true[above] + tol[above]).all() and (g[above] >= caps[above] - tol[above]).all()
        checked[0] += int(below.sum())
        checked[1] += int(above.sum())
    assert checked[0] > 500 and checked[1] > 500, checked
