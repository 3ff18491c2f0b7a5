"""Start tables (afm/starts.py): Gauss-Newton from tabulated closest points, against the cold
solve and the float64 reference, on every device, in random scenes of every shape."""

import numpy as np
import pytest

import afm
from afm import generate
from afm import reference as ref
from afm.scene import Obstacle, Planner
from afm.starts import build_start_table
from afm.field import obstacle_array


def hard_scene(rng):
    """Random cones, cylinders, truncated cones and ellipsoids, and three general
    superquadrics: an elliptic cusped cone, a tapered one, a tapered odd-exponent shape."""
    sc = generate.random_scene(rng, 5, planner=Planner(lambda0=0.2, theta=0.3),
                               shapes=("cone", "cylinder", "truncated_cone", "ellipsoid"))
    extra = (Obstacle.superquadric((20, 20, 3), (3, 2, 4), (1, 1, 0.3), 0.0),
             Obstacle.superquadric((30, 10, 2), (3, 2, 3), (1, 1, 0.45), -0.3),
             Obstacle.superquadric((10, 30, 2), (2.5, 1.5, 2), (0.6, 1.4, 2.0), 0.3))
    return sc.replace(obstacles=sc.obstacles + extra)


def test_started_distances_match_reference(device, rng):
    """Distances started from the tables are the global ones as often as the cold solve's:
    points over the scene's bounds and 10 % beyond (outside the tables: cold), and near
    every obstacle (inside, across rims, creases and apexes)."""
    sc = hard_scene(rng)
    rows = sc.obstacle_rows
    lo, hi = (np.asarray(b) for b in sc.bounds)
    pts = [rng.uniform(lo - 0.1 * (hi - lo), hi + 0.1 * (hi - lo), size=(150, 3))]
    pts += [rows[k, :3] + rng.normal(size=(25, 3)) * rows[k, 3:6].max() for k in range(len(rows))]
    pts = np.vstack(pts)
    started = afm.closest_points(pts, sc, device=device, starts=32)
    cold = afm.closest_points(pts, sc, device=device)
    refs = [ref.closest_points(pts, rows[k]) for k in range(len(rows))]
    want = np.stack([r["dist"] for r in refs], axis=1)
    inside = np.stack([r["inside"] for r in refs], axis=1)
    tol = 1e-4 * (1.0 + want)
    assert np.isfinite(started.dist).all()
    worse = np.sum(started.dist > want + tol)
    worse_cold = np.sum(cold.dist > want + tol)
    # a short solve from a start near the answer lands on a farther local minimum about as
    # rarely as the cold solve (both ~0.1-0.3 % of pairs in these shapes)
    assert worse <= 2 * worse_cold + 0.002 * want.size, (worse, worse_cold, want.size)
    assert np.mean(np.abs(started.dist - want) <= tol) >= 0.99
    # no answer nearer than the surface allows (the reference samples densely)
    assert np.all(started.dist >= want - 1e-3 * (1.0 + want))
    assert np.mean((started.signed < 0) == inside) >= 0.999


def test_started_distances_inside(device, rng):
    """Inside elongated ellipsoids, cylinders and truncated cones the closest point jumps across
    inner medial surfaces, nearer each other than a cell's size at 16 nodes per axis: started
    solves are the global ones as often as the cold solve's (cells with a corner inside whose
    corners' normals turn by more than ~41° are solved cold; before, 14 of 5,325 pairs farther
    than the reference in one draw, the cold solve 1)."""
    obs = [Obstacle.ellipsoid((10 + 12 * j, 10, 0), (b * rng.uniform(1.5, 3.0), b, rng.uniform(1.5, 4.0)))
           for j, b in enumerate(rng.uniform(1.0, 3.0, size=3))]
    obs.append(Obstacle.cylinder((10, 25, 0), rng.uniform(2, 5), rng.uniform(2, 5)))
    obs.append(Obstacle.truncated_cone((25, 25, 0), rng.uniform(3, 5), rng.uniform(1.5, 3), rng.uniform(2, 5),
                                       f=float(rng.choice([4.0, 10.0]))))
    rows = np.stack([o.row() for o in obs])
    pts = np.vstack([rows[k, :3] + rng.uniform(-1, 1, size=(400, 3)) * rows[k, 3:6] for k in range(len(rows))])
    pts = pts[np.any([ref.gamma(pts, row) < 1.0 for row in rows], axis=0)]
    box = ((0.0, 0.0, 0.0), (40.0, 35.0, 10.0))
    started = afm.closest_points(pts, obs, device=device, starts=16, box=box)
    cold = afm.closest_points(pts, obs, device=device)
    want = np.stack([ref.closest_points(pts, row)["dist"] for row in rows], axis=1)
    tol = 1e-4 * (1.0 + want)
    worse, worse_cold = np.sum(started.dist > want + tol), np.sum(cold.dist > want + tol)
    assert worse <= worse_cold + 5e-4 * want.size, (worse, worse_cold, want.size)


def test_start_table_cells(device, rng):
    """Every obstacle but spheres gets a table; almost every cell starts a solve; the corner
    answers are the cold solve's at the grid's nodes."""
    sc = hard_scene(rng)
    sc = sc.replace(obstacles=sc.obstacles + (Obstacle.sphere((5, 5, 5), 2.0),))
    rows = sc.obstacle_rows
    st, info = build_start_table(rows, obstacle_array(rows.astype(np.float32), device), sc.bounds, device, 12)
    assert info.obstacles == tuple(range(len(rows) - 1))
    assert info.n == 12 and info.seconds > 0.0
    assert 0.8 < info.smooth <= 1.0 and 0.0 <= info.mixed < info.smooth
    nodes = st.nodes.numpy().reshape(len(info.obstacles), 12 ** 3, 4)
    grid = st.grid.numpy()
    k = 3
    g = grid[k]
    idx = rng.integers(0, 12, size=(20, 3))
    xi = g[0:3] + idx * g[6:9]
    x = rows[k, :3] + g[9] * np.sinh(xi)
    want = ref.closest_points(x, rows[k])
    got = nodes[k, (idx[:, 2] * 12 + idx[:, 1]) * 12 + idx[:, 0], :3] + rows[k, :3]
    near = np.linalg.norm(got - want["q"], axis=1) <= 1e-3 * (1 + want["dist"])
    assert np.mean(near) >= 0.9


def ref_velocity(sc, pts):
    pl = sc.planner
    return ref.velocity(pts, sc.obstacle_rows, np.asarray(sc.goal), formulation="afm", speed=sc.uav.speed,
                        d0=sc.uav.safety_radius, rho0=pl.rho0, sigma0=pl.sigma0, lambda0=pl.lambda0, theta=pl.theta)


def test_field_with_start_tables(device, rng, table1):
    """v_d from started solves as close to the float64 reference as the cold field's (Table 1
    and a random scene), and close to the cold field."""
    for sc in (table1, hard_scene(rng)):
        lo, hi = (np.asarray(b) for b in sc.bounds)
        pts = rng.uniform(lo, hi, size=(300, 3))
        f = afm.Field(sc, device=device, formulation="afm", starts=24)
        assert f.start_info is not None and f.start_info.n == 24
        got = f.evaluate(pts)
        cold = afm.Field(sc, device=device, formulation="afm", starts=False).evaluate(pts)
        assert got.nonconverged.sum() <= cold.nonconverged.sum() + 1  # these shapes miss ~1 in 10³ cold too
        want = ref_velocity(sc, pts)
        err = np.linalg.norm(got.velocity - want, axis=1) / sc.uav.speed
        err_cold = np.linalg.norm(cold.velocity - want, axis=1) / sc.uav.speed
        # the float32 budget of test_field (1e-4 C at 99 % of the points): the started and the
        # cold solves end within the tolerances, a few 1e-5 C apart at some points
        assert np.quantile(err, 0.99) <= max(1e-4, 2.0 * np.quantile(err_cold, 0.99)), (np.quantile(err, 0.99), np.quantile(err_cold, 0.99))
        dv = np.linalg.norm(got.velocity - cold.velocity, axis=1) / sc.uav.speed
        assert np.quantile(dv, 0.95) <= 1e-4 and np.mean(dv <= 1e-3) >= 0.99, (np.quantile(dv, 0.95), np.mean(dv <= 1e-3))


def test_start_tables_auto(device, table1, monkeypatch):
    """"auto" builds the tables at the first launch of START_AUTO_POINTS points or more."""
    monkeypatch.setattr(afm.field, "START_AUTO_POINTS", 64)
    pts = np.random.default_rng(0).uniform(table1.bounds[0], table1.bounds[1], size=(80, 3))
    f = afm.Field(table1, device=device, formulation="afm")
    f.start_nodes = 8  # a small table: the threshold is what is tested
    f.evaluate(pts[:10])
    assert f.start_info is None
    f.evaluate(pts)
    assert f.start_info is not None and f.start_info.obstacles == (4, 5, 6)
    assert afm.Field(table1, device=device, formulation="ifds", starts=True).start_info is None  # "ifds" solves no distance
    big = afm.Field(table1, device=device, formulation="afm")
    big.start_nodes = 1000  # tables beyond START_MAX_BYTES: "auto" leaves them off
    big.evaluate(pts)
    assert big.start_info is None


def test_start_table_errors(table1):
    with pytest.raises(ValueError, match="starts="):
        afm.Field(table1, device="cpu", starts="yes")
    with pytest.raises(ValueError, match="starts="):
        afm.Field(table1, device="cpu", starts=1)
    with pytest.raises(ValueError, match="needs box"):
        afm.closest_points([[0.0, 0.0, 0.0]], table1.obstacle_rows, device="cpu", starts=8)
    rows = table1.obstacle_rows
    with pytest.raises(ValueError, match="box"):
        build_start_table(rows, obstacle_array(rows.astype(np.float32), "cpu"), ((0, 0, 0), (1, 1, np.nan)), "cpu", 8)
    with pytest.raises(ValueError, match="START_MAX_BYTES"):
        build_start_table(rows, obstacle_array(rows.astype(np.float32), "cpu"), table1.bounds, "cpu", 1000)
    with pytest.raises(ValueError, match="nodes per axis"):
        build_start_table(rows, obstacle_array(rows.astype(np.float32), "cpu"), table1.bounds, "cpu", 1)


def test_sorted_launch_is_the_same_field(device, table1):
    """Points taken in Morton order (the CUDA default for "afm") give every point its own v_d."""
    pts = np.random.default_rng(1).uniform(np.asarray(table1.bounds[0]) - 5, table1.bounds[1], size=(5000, 3))
    a = afm.Field(table1, device=device, formulation="afm", starts=8, sort=True)
    b = afm.Field(table1, device=device, formulation="afm", starts=8, sort=False)
    assert a.sort and not b.sort
    assert np.array_equal(a.evaluate(pts).velocity, b.evaluate(pts).velocity)
    for split in (True, False):  # passes over pairs, and the one-pass kernel; coarser keys
        c = afm.Field(table1, device=device, formulation="afm", starts=8, sort=True, split=split)
        c.sort_bits = 4
        d = afm.Field(table1, device=device, formulation="afm", starts=False, sort=False, split=split)
        d.starts, d.start_info = c.starts, c.start_info
        assert c.sort and c.split == split
        assert np.array_equal(c.evaluate(pts).velocity, d.evaluate(pts).velocity)
    c.sort_bits = 11
    with pytest.raises(ValueError, match="sort_bits must be in 1..10"):
        c.evaluate(pts)
    assert not afm.Field(table1, device=device, formulation="ifds", sort=True).sort  # "ifds": memory-bound, unsorted


def test_seed_order_is_the_morton_order(device, rng, table1):
    """afm.paths.seed_order (kernels/order.py morton_order and Warp's radix sort) against
    NumPy: keys of 3 × bits interleaved cell indices over the box (points beyond it on its
    faces), float32 as the kernel computes them, sorted stably."""
    from afm.paths import seed_order

    lo, hi = (np.asarray(b, dtype=np.float64) for b in table1.bounds)
    pts = rng.uniform(lo - 5, hi + 5, size=(3000, 3))
    pts[:40] = pts[40:80]  # ties keep their order
    for bits in (10, 4):
        cells = (1 << bits) / (hi - lo)
        g = (pts.astype(np.float32) - lo.astype(np.float32)) * cells.astype(np.float32)
        c = np.where(g > 0, np.minimum(np.floor(g), (1 << bits) - 1), 0).astype(np.int64)
        keys = np.zeros(len(pts), np.int64)
        for b in range(bits):
            for a in range(3):
                keys |= ((c[:, a] >> b) & 1) << (3 * b + a)
        assert np.array_equal(seed_order(pts, table1.bounds, device, bits), np.argsort(keys, kind="stable"))


def test_two_passes_are_the_one_pass_field(device, rng, table1):
    """The passes over pairs (kernels/pairs.py, the default) give the one-pass v_d and its
    non-converged counts, on Table 1, a random scene of every shape (8 obstacles) and one of
    spheres and a general shape alone; points beyond the tables' box (no start: the cold
    solve) and near every surface."""
    blob = Obstacle.superquadric((15, 15, 4), (4, 2.5, 3), (0.7, 1.3, 0.8), 0.2)
    few = generate.random_scene(rng, 3, shapes=("sphere",))
    mixed = 0
    for sc in (table1, hard_scene(rng), few.replace(obstacles=few.obstacles + (blob,))):
        rows = sc.obstacle_rows
        lo, hi = (np.asarray(b) for b in sc.bounds)
        pts = np.vstack([rng.uniform(lo - 0.2 * (hi - lo), hi + 0.2 * (hi - lo), size=(400, 3))]
                        + [rows[k, :3] + rng.normal(size=(40, 3)) * rows[k, 3:6].max() for k in range(len(rows))])
        two = afm.Field(sc, device=device, formulation="afm", starts=16)
        one = afm.Field(sc, device=device, formulation="afm", starts=16, split=False)
        one.starts, one.start_info = two.starts, two.start_info  # the same tables
        assert two.split and not one.split
        a, b = two.evaluate(pts), one.evaluate(pts)
        listed = two._pairs[0][4].numpy()  # pairs for the cold solve, then in mixed cells per kind
        assert listed[0] > 0  # at least the points beyond the tables' box
        mixed += int(listed[1:].sum())
        # the same solves, but compiled in other kernels: a solve that ends at the edge of the
        # convergence test (a cone's rim seen from below, f just above 1/2: D* right to 2e-5 m)
        # can pass it in one and not the other (measured: 1 point of 720 in one draw)
        flips = int(np.sum(a.nonconverged != b.nonconverged))
        assert flips <= 0.005 * len(pts), (flips, len(pts))
        # where a solve needs the cold one, the one pass solves every obstacle of the point in
        # full, the passes over pairs that pair alone (the others keep the warm solve's answer,
        # whose Gauss-Newton stops earlier, as everywhere else): the bounds of
        # test_field_with_start_tables on the change, and as near the float64 field
        d = np.linalg.norm(a.velocity - b.velocity, axis=1) / sc.uav.speed
        assert np.quantile(d, 0.95) <= 1e-4 and np.mean(d <= 1e-3) >= 0.99, (np.quantile(d, 0.95), np.mean(d <= 1e-3))
        want = ref_velocity(sc, pts)
        err_two = np.linalg.norm(a.velocity - want, axis=1) / sc.uav.speed
        err_one = np.linalg.norm(b.velocity - want, axis=1) / sc.uav.speed
        # 16 nodes per axis leave some warm answers on a farther minimum (up to 0.8 m: the hard
        # scene's shapes of revolution); the one pass re-solves them cold where the point has
        # another pair to re-solve, the passes over pairs do not. Outside every obstacle, as
        # near the float64 field (measured in 40 draws: the 99th percentile <= 6e-5 both ways);
        # everywhere, at most 1 % of the points more than 1e-3 off beyond the one pass's
        # (measured: <= 2 of 720). Before the tables' inside cells across medial surfaces went
        # cold (kernels/starts.py INSIDE_TURN), both had ~1 % of such points in some draws,
        # mostly inside obstacles: the 99th percentile over all points was a coin toss
        out = np.all([ref.gamma(pts, row) >= 1.0 for row in rows], axis=0)
        q_two, q_one = np.quantile(err_two[out], 0.99), np.quantile(err_one[out], 0.99)
        assert q_two <= max(5e-4, 2.0 * q_one), (q_two, q_one)
        n_two, n_one = int((err_two > 1e-3).sum()), int((err_one > 1e-3).sum())
        assert n_two <= n_one + 0.01 * len(pts), (n_two, n_one, len(pts))
    assert mixed > 0  # the lean passes ran


def test_mixed_cells_leave_few_pairs_cold(device, rng, table1):
    """Far above Table 1's elliptic cone the cells hold rim and sheet answers, and the warm solve
    from the blend of all of a cell's corners stalls there: the lean pass starts one solve per
    kind from the blend of that kind's corners (a stalled blend sent ~0.4 % of the pairs to the
    cold solve), and v_d at the points it solved is the float64 field's."""
    import warp as wp

    lo, hi = (np.asarray(b) for b in table1.bounds)
    n = 20_000
    pts = rng.uniform(lo, hi, size=(n, 3)).astype(np.float32)
    f = afm.Field(table1, device=device, formulation="afm", starts=True)
    p = wp.array(pts, dtype=wp.vec3, device=device)
    v = wp.empty(n, dtype=wp.vec3, device=device)
    bad = wp.empty(n, dtype=wp.int32, device=device)
    f.launch(p, v, bad)
    _, _, todo, _, counts = f._pairs[0]
    listed = counts.numpy()
    assert listed[0] <= 1e-3 * n * f._pair_obstacle.shape[0], listed  # pairs left to the cold solve
    # the points of the lean passes' pairs (each kind's part of the list)
    codes, first = [], 0
    for q, (_, solved, _) in enumerate(f._solve):
        codes.append(todo.numpy()[first:first + listed[1 + q]])
        first += solved.shape[0] * n
    mixed = np.unique(np.concatenate(codes) % n)
    assert mixed.size > 100, mixed.size
    mine = rng.choice(mixed, size=min(300, mixed.size), replace=False)
    err = np.linalg.norm(v.numpy()[mine] - ref_velocity(table1, pts[mine].astype(float)), axis=1) / table1.uav.speed
    assert np.quantile(err, 0.99) <= 1e-4 and bad.numpy()[mine].sum() == 0, (np.quantile(err, 0.99), bad.numpy()[mine].sum())


_LEAN_PROBES = {}  # solver -> kernel


def lean_probe(scene, k: int, pts, device, solve=None, tables=None):
    """(distance, converged, in a mixed cell) of obstacle k's lean solve (started(solve, True):
    one warm solve per kind of start, the nearest kept; closest_warm by default) at each point,
    and the tables it used (built over the scene's bounds unless given)."""
    import warp as wp

    from afm.kernels.geometry import STATUS_CONVERGED, closest_warm, load_obstacle, obstacle_row
    from afm.kernels.starts import StartTable, start_cell, started

    solve = solve or closest_warm
    if solve not in _LEAN_PROBES:
        lean = started(solve, True)

        @wp.kernel(module="unique")
        def probe(rows: wp.array(dtype=obstacle_row), st: StartTable, k: int, xs: wp.array(dtype=wp.vec3),
                  dist: wp.array(dtype=float), ok: wp.array(dtype=wp.int32), mixed: wp.array(dtype=wp.int32)):
            i = wp.tid()
            o = load_obstacle(rows, k)
            c = lean(o, xs[i], st, k)
            dist[i] = c.dist
            ok[i] = wp.where(c.status == STATUS_CONVERGED, 1, 0)
            base, fr, flag = start_cell(st, k, xs[i] - o.center)
            mixed[i] = wp.where(flag > 1.5, 1, 0)

        _LEAN_PROBES[solve] = probe
    rows = obstacle_array(scene.obstacle_rows, device)
    if tables is None:
        tables, _ = build_start_table(scene.obstacle_rows, rows, scene.bounds, device)
    n = len(pts)
    out = [wp.empty(n, dtype=t, device=device) for t in (float, wp.int32, wp.int32)]
    wp.launch(_LEAN_PROBES[solve], dim=n, device=device,
              inputs=[rows, tables, int(k), wp.array(np.asarray(pts, np.float32), dtype=wp.vec3, device=device), *out])
    return (*(x.numpy() for x in out), tables)


def test_lean_solves_settle_the_cusped_rim(device, rng, table1):
    """Beside Table 1's cusped elliptic cone (f = 0.3), where the nearest point is its rim, the
    cells hold rim and sheet answers: the sheet's solve runs down onto the crease and stops
    there unconverged while the rim's own solve converges. The lean solves (closest_any's
    first try in mixed cells, the tracer's lean pairs) take the rim answer there instead of
    handing the pair to the cold solve (the tracer's 194 cold pairs per step, 96 % of them
    these), and it is the float64 reference's distance."""
    k = 4  # obstacle 5
    row = table1.obstacle_rows[k]
    n = 2000
    # above the rim on the side the trace benchmark's paths pass (local x, y, z in m)
    pts = row[:3] + rng.uniform((-5.2, -5.7, 1.8), (-4.0, -4.8, 2.6), size=(n, 3))
    dist, ok, mixed, _ = lean_probe(table1, k, pts, device)
    want = ref.closest_points(pts, row)
    on_rim = np.abs(want["q"][:, 2] - row[2]) <= 1e-3 * row[5]
    sel = (mixed == 1) & on_rim
    assert sel.sum() >= 100, sel.sum()
    # before, about half of these (51 % converged in one draw) went to the cold solve
    assert ok[sel].mean() >= 0.995, ok[sel].mean()
    err = np.abs(dist[sel & (ok == 1)] - want["dist"][sel & (ok == 1)])
    assert err.max() <= 1e-4 * (1.0 + want["dist"].max()), err.max()
    # random cones of every kind (hard_scene), points about them in mixed cells: converged lean
    # answers are the nearest (six draws: 1,131 of 1,392 converged before, 1,371 after, none
    # farther than the reference either way)
    sc = hard_scene(rng)
    rows_np = sc.obstacle_rows
    tables = None
    conv = total = worse = 0
    for k in np.where(rows_np[:, 8] < 1.0)[0]:
        pts = rows_np[k, :3] + rng.normal(size=(n, 3)) * rows_np[k, 3:6].max() * 1.5
        dist, ok, mixed, tables = lean_probe(sc, k, pts, device, tables=tables)
        want = ref.closest_points(pts, rows_np[k])
        sel = (mixed == 1) & ~want["inside"]
        good = sel & (ok == 1)
        total += int(sel.sum())
        conv += int(good.sum())
        worse += int(np.sum(dist[good] > want["dist"][good] + 1e-4 * (1.0 + want["dist"][good])))
    assert total >= 50, total
    assert conv >= 0.95 * total and worse <= 0.002 * conv, (conv, total, worse)


def test_warm_meridian_solves_go_on_past_a_stall(device, rng, table1):
    """Lean solves (one warm solve per kind of start, the nearest kept) about Table 1's cone
    of revolution (f = 0.4), for points far off it whose nearest point is its rim: the sheet
    start's safeguarded meridian Newton stopped halfway (t ≈ 0.35) with its bracket shrunk
    onto a stall, unconverged, and the pair went cold; it goes on once from there (to the rim
    or the sheet's own minimum), and the answers are the float64 reference's distances."""
    from afm.kernels.pairs import warm_revolution

    k = 5  # obstacle 6: axes (3, 3, 6), f = 0.4
    row = table1.obstacle_rows[k]
    pts = row[:3] + rng.uniform((-7.5, -17.5, 5.5), (-6.0, -16.5, 6.5), size=(20_000, 3))
    dist, ok, mixed, _ = lean_probe(table1, k, pts, device, solve=warm_revolution)
    sel = mixed == 1
    assert sel.sum() >= 5000, sel.sum()
    # before, 0.13 % of these (2 of 1,566 in one draw) stalled unconverged
    assert ok[sel].mean() >= 0.9998, (ok[sel].mean(), sel.sum())
    some = rng.choice(np.where(sel & (ok == 1))[0], size=300, replace=False)
    want = ref.closest_points(pts[some], row)
    assert np.abs(dist[some] - want["dist"]).max() <= 1e-4 * (1.0 + want["dist"].max())


def test_two_passes_where_they_apply(device, rng, table1):
    """Two passes for "afm" over at most UNROLL_MAX_TERMS superquadrics without culling alone."""
    assert afm.Field(table1, device=device, formulation="afm").split
    assert not afm.Field(table1, device=device, formulation="afm", split=False).split
    assert not afm.Field(table1, device=device, formulation="ifds").split
    assert not afm.Field(table1.replace(planner={"nearest": 4}), device=device, formulation="afm").split
    many = generate.random_scene(rng, afm.field.UNROLL_MAX_TERMS + 1)
    assert not afm.Field(many, device=device, formulation="afm").split


def test_field_switch_errors(table1):
    for name in ("unroll", "sort", "split"):
        with pytest.raises(ValueError, match=f"{name}='yes'; expected True, False or None"):
            afm.Field(table1, device="cpu", **{name: "yes"})


def test_two_pass_kernel_errors():
    from afm.kernels import pairs

    with pytest.raises(ValueError, match="terms must be in 1..8"):
        pairs.combine_pairs_kernel(9, 0)
    with pytest.raises(ValueError, match="mask of 3 bits"):
        pairs.combine_pairs_kernel(3, 8)
    with pytest.raises(ValueError, match="kind must be one of"):
        pairs.solve_pairs_kernel(5)
