"""Culling: only the m nearest obstacles per point, against the full sum."""

import numpy as np
import pytest

import afm
from afm import generate
from afm import reference as ref
from afm.scene import Planner, SceneError
from test_paths import check_outside

BOX = ((0.0, 0.0, 0.0), (60.0, 60.0, 12.0))
# measured on random 64- and 128-obstacle scenes, m = 16 (docs/method.md §6): "ifds"
# |Δv|/C ≤ 1.1e-4 (p99 6e-5), "afm" ≤ 7.4e-3 (p99 1.6e-3, 2·10⁴ points); the bounds leave room
BOUNDS = {"ifds": (3e-4, 1e-3), "afm": (5e-3, 2e-2)}


def many(rng, k, **planner):
    return generate.random_scene(rng, k, box=BOX, size=(1.0, 3.0), planner=Planner(lambda0=0.2, **planner))


def outside(sc, pts):
    eta, _ = ref.obstacle_terms(pts, sc.obstacle_rows, np.asarray(sc.goal), formulation="afm", d0=sc.uav.safety_radius)
    return eta.min(axis=1) > 0.0


@pytest.mark.parametrize("formulation", ["ifds", "afm"])
def test_culled_field_stays_near_the_full_sum(device, rng, formulation):
    """Culled (m = 16) against the full sum of the same kernel, whose own agreement with the
    float64 reference is tests/test_field.py's; here the change culling makes."""
    p99_bound, max_bound = BOUNDS[formulation]
    errs = []
    for _ in range(3):
        sc = many(rng, 64)
        pts = rng.uniform(BOX[0], BOX[1], size=(2000 if formulation == "ifds" else 600, 3))
        full = afm.Field(sc, device=device, formulation=formulation).evaluate(pts).velocity
        got = afm.Field(sc.replace(planner={"nearest": 16}), device=device, formulation=formulation).evaluate(pts)
        assert np.isfinite(got.velocity).all()
        errs.append(np.linalg.norm(got.velocity - full, axis=1) / sc.uav.speed)
    errs = np.concatenate(errs)
    print(formulation, "max", errs.max(), "p99", np.quantile(errs, 0.99), "median", np.median(errs))
    assert np.quantile(errs, 0.99) <= p99_bound
    assert errs.max() <= max_bound


def test_culled_field_matches_reference_where_smooth(device, rng):
    """The culled "ifds" field against the float64 full sum at smooth outside points."""
    sc = many(rng, 64)
    pts = rng.uniform(BOX[0], BOX[1], size=(300, 3))
    pts = pts[outside(sc, pts)]
    pl = sc.planner
    kw = dict(formulation="ifds", speed=sc.uav.speed, d0=sc.uav.safety_radius, rho0=pl.rho0, sigma0=pl.sigma0,
              lambda0=pl.lambda0, theta=pl.theta)
    want = ref.velocity(pts, sc.obstacle_rows, np.asarray(sc.goal), **kw)
    got = afm.Field(sc.replace(planner={"nearest": 16}), device=device, formulation="ifds").evaluate(pts).velocity
    err = np.linalg.norm(got - want, axis=1) / sc.uav.speed
    assert np.quantile(err, 0.99) <= BOUNDS["ifds"][0] and err.max() <= BOUNDS["ifds"][1]


def test_culling_changes_nothing_when_every_obstacle_fits(device, rng):
    sc = many(rng, 10)
    pts = rng.uniform(BOX[0], BOX[1], size=(500, 3))
    for form in ("ifds", "afm"):
        full = afm.Field(sc, device=device, formulation=form).evaluate(pts).velocity
        culled = afm.Field(sc.replace(planner={"nearest": 10}), device=device, formulation=form).evaluate(pts).velocity
        np.testing.assert_array_equal(culled, full)


def test_more_culling_is_a_larger_change(rng):
    sc = many(rng, 48)
    pts = rng.uniform(BOX[0], BOX[1], size=(2000, 3))
    pts = pts[outside(sc, pts)]
    full = afm.Field(sc, device="cpu", formulation="ifds").evaluate(pts).velocity
    med = [np.median(np.linalg.norm(afm.Field(sc.replace(planner={"nearest": m}), device="cpu", formulation="ifds")
                                    .evaluate(pts).velocity - full, axis=1)) for m in (2, 6, 16)]
    assert med[0] > med[1] > med[2]


def test_culled_paths_never_enter_obstacles(device, rng):
    """Random scenes of 40 obstacles traced with m = 8: no accepted point inside one, and the
    least clearance is over every obstacle (the steps see only the 8 nearest), by the kernel's
    own distances."""
    reached = 0
    for j in range(12):
        sc = generate.random_scene(rng, 40, planner=Planner(max_steps=250, nearest=8))
        for form in ("afm", "ifds"):
            tr = afm.trace(sc, [sc.start], formulation=form, device=device)
            check_outside(sc, tr, f"scene {j} {form}")
            reached += int(tr.status[0] == afm.Status.reached)
            n = int(tr.count[0]) - int(tr.status[0] == afm.Status.reached)
            if not tr.nonconverged[0]:
                want = float(afm.closest_points(tr.points[0, :n], sc, device=device).signed.min()) - sc.uav.safety_radius
                assert abs(float(tr.min_clearance[0]) - want) <= 1e-3 + 1e-4 * abs(want), (j, form)
    assert reached >= 6


def test_culled_least_clearance_is_over_every_obstacle(device, rng):
    """With m = 1 a step's field sees one obstacle, yet the reported least clearance is the least
    over every obstacle at the path's points, both formulations (the kernel's own distances),
    and every accepted point keeps it above the margin: the steps' clearance covers the
    obstacles left out too (before, 10-15 % of such paths stepped into a left-out shell)."""
    sc = generate.random_scene(rng, 40, planner=Planner(max_steps=150, nearest=1))
    lo, hi = (np.asarray(b) for b in sc.bounds)
    seeds = np.vstack([sc.start, rng.uniform(lo, hi, size=(23, 3))])
    checked = 0
    for form in ("afm", "ifds"):
        tr = afm.trace(sc, seeds, formulation=form, device=device)
        for i in range(len(seeds)):
            if tr.nonconverged[i]:
                continue
            n = int(tr.count[i]) - int(tr.status[i] == afm.Status.reached)
            want = float(afm.closest_points(tr.points[i, :n], sc, device=device).signed.min()) - sc.uav.safety_radius
            assert abs(float(tr.min_clearance[i]) - want) <= 1e-3 + 1e-4 * abs(want), (form, i)
            if tr.status[i] != afm.Status.collided:
                assert want > 0.0, (form, i, want, afm.Status(int(tr.status[i])).name)
            checked += 1
    assert checked >= 30


def test_ten_thousand_obstacles(rng):
    """A 10⁴-obstacle scene evaluates with m = 16 (linear in K) and stays near the full sum."""
    sc = generate.random_scene(rng, 10_000, box=((0, 0, 0), (400, 400, 20)), size=(1.0, 3.0))
    pts = rng.uniform((0, 0, 0), (400, 400, 20), size=(400, 3))
    gam = np.stack([ref.gamma(pts, r) for r in sc.obstacle_rows], axis=1)
    pts = pts[(gam > 1.0).all(axis=1)][:8]
    culled = afm.Field(sc.replace(planner={"nearest": 16}), device="cpu", formulation="ifds").evaluate(pts)
    full = afm.Field(sc, device="cpu", formulation="ifds").evaluate(pts)
    err = np.linalg.norm(culled.velocity - full.velocity, axis=1) / sc.uav.speed
    assert err.max() <= BOUNDS["ifds"][1]


@pytest.mark.parametrize("bad", [-1, 17, 2.5, True])
def test_nearest_out_of_range_is_refused(bad):
    with pytest.raises(SceneError, match="nearest"):
        Planner(nearest=bad)


def test_nearest_with_too_many_meshes_is_refused(rng):
    from afm.field import terms_used

    assert terms_used(40, 2, 8) == 10 and terms_used(40, 2, 0) == 42 and terms_used(5, 2, 8) == 7
    with pytest.raises(ValueError, match="nearest <= 13"):
        terms_used(40, 3, 16)


def test_nearest_obstacles_kernel(device, rng):
    """kernels/field.py nearest_obstacles against NumPy on fresh random scenes and points: the
    m least keys Γ − 1 in ascending order (ties in index order) and the moments Σ 1/η^n
    (n = 1..4) of the others, η > 0; with an obstacle whose Γ overflows float32 (exponent
    64 far away) and copies of obstacles (exact ties, kept in index order)."""
    import warp as wp

    from afm.field import field_params, obstacle_array
    from afm.kernels import field as kf
    from afm.scene import Obstacle

    @wp.kernel(enable_backward=False, module="unique")
    def select(points: wp.array(dtype=wp.vec3), rows: wp.array(dtype=kf.obstacle_row), count: int, m: int,
               prm: kf.FieldParams, sel_out: wp.array2d(dtype=wp.int32), far_out: wp.array(dtype=wp.vec4)):
        i = wp.tid()
        sel, far, rest = kf.nearest_obstacles(rows, count, points[i], m, prm)
        for s in range(m):
            sel_out[i, s] = sel[s]
        far_out[i] = far

    checked = 0
    for k, m in ((20, 1), (40, 5), (128, 16), (17, 16)):
        sc = many(rng, k, formulation="ifds")
        far_one = Obstacle.superquadric((500.0, 500.0, 5.0), (3.0, 3.0, 3.0), (32.0, 32.0, 32.0), 0.0)
        # copies of a few obstacles (later indices): exact ties, the lower index kept first
        twins = rng.choice(len(sc.obstacles), size=4, replace=False)
        sc = sc.replace(obstacles=sc.obstacles + (far_one,) + tuple(sc.obstacles[t] for t in twins))
        pairs = [(int(t), len(sc.obstacles) - 4 + q) for q, t in enumerate(twins)]
        n, kk = 300, len(sc.obstacles)
        pts = rng.uniform(BOX[0], BOX[1], size=(n, 3))
        sel = wp.empty((n, m), dtype=wp.int32, device=device)
        far = wp.empty(n, dtype=wp.vec4, device=device)
        wp.launch(select, dim=n, inputs=[wp.array(pts.astype(np.float32), dtype=wp.vec3, device=device),
                                         obstacle_array(sc.obstacle_rows, device), kk, m, field_params(sc)],
                  outputs=[sel, far], device=device)
        keys = np.stack([ref.gamma(pts, r) for r in sc.obstacle_rows], axis=1) - 1.0
        big = np.finfo(np.float32).max
        assert (keys[:, kk - 5] > big).all()  # the far one overflows float32
        got, fm = sel.numpy(), far.numpy().astype(np.float64)
        for i in range(n):
            g = got[i]
            assert len(set(g.tolist())) == m and g.min() >= 0 and g.max() < kk
            kg = keys[i, g]
            rest = np.setdiff1d(np.arange(kk), g)
            tol = 1e-5 * np.maximum(1.0, np.abs(keys[i]))
            # ascending, and none left out below any chosen (to float32 rounding)
            assert (np.diff(kg) >= -tol[g][1:]).all()
            pos = {int(o): q for q, o in enumerate(g)}
            for a, b in pairs:  # an exact tie: b only after a, and only with a
                assert b not in pos or (a in pos and pos[a] < pos[b]), (i, a, b, g)
            assert kg.max() <= keys[i, rest].min() + tol[rest].max()
            e = keys[i, rest]
            e = e[(e > 0) & (e <= big)]
            want = np.array([np.sum(e ** -q) for q in range(1, 5)])
            # the kernel's η = Γ - 1 in float32 is off by some ulps of Γ, which a point close to
            # a surface (η ≪ 1) sees magnified in η^-n: n η^-(n+1) δη per obstacle
            d_eta = 20.0 * np.finfo(np.float32).eps * (1.0 + e)
            slack = np.array([np.sum(q * e ** -(q + 1) * d_eta) for q in range(1, 5)])
            assert (np.abs(fm[i] - want) <= 2e-4 * want + slack + 1e-30).all(), (i, fm[i], want)
            checked += 1
    assert checked == 1200
