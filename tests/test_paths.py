"""The tracer: exact cases, symmetry, integrator order, and 500 random scenes."""

import numpy as np
import pytest

import afm
from afm import generate
from afm import reference as ref
from afm.paths import Status
from afm.scene import Obstacle, Planner, Scene, UAV


def empty_scene(**planner):
    return Scene((0.0, 0.0, 1.0), (30.0, 20.0, 5.0), (), ((-5, -5, -5), (35, 25, 10)), UAV(), Planner(**planner))


@pytest.mark.parametrize("integrator", ["euler", "rk4"])
def test_empty_scene_is_a_straight_line(device, integrator):
    sc = empty_scene(integrator=integrator, step=0.7)
    p = afm.plan(sc, device=device)
    assert p.status == Status.reached and p.success
    exact = float(np.linalg.norm(np.subtract(sc.goal, sc.start)))
    assert p.length == pytest.approx(exact, rel=1e-6)
    d = np.subtract(sc.goal, sc.start) / exact
    off = (p.points - sc.start) - np.outer((p.points - sc.start) @ d, d)
    assert np.abs(off).max() < 1e-4
    assert np.allclose(p.points[-1], sc.goal)
    assert p.max_turn < 1e-3


def mirror(sc: Scene) -> Scene:
    m = lambda p: (p[0], -p[1], p[2])  # noqa: E731
    obs = tuple(Obstacle(o.shape, m(o.center), o.axes, o.exponents, o.taper) for o in sc.obstacles)
    lo, hi = sc.bounds
    return Scene(m(sc.start), m(sc.goal), obs, ((lo[0], -hi[1], lo[2]), (hi[0], -lo[1], hi[2])), sc.uav, sc.planner)


def test_mirrored_scene_gives_mirrored_path(device, table1):
    p = afm.plan(table1, device=device)
    q = afm.plan(mirror(table1), device=device)
    assert p.status == q.status == Status.reached
    n = min(len(p.points), len(q.points))
    assert abs(len(p.points) - len(q.points)) <= 1
    assert np.abs(p.points[:n] * [1, -1, 1] - q.points[:n]).max() < 1e-2


def test_symmetric_scene_keeps_path_in_its_plane(device):
    obs = (Obstacle.sphere((20.0, 6.0, 0.0), 5.0), Obstacle.sphere((20.0, -6.0, 0.0), 5.0),
           Obstacle.cylinder((30.0, 4.0, 0.0), 2.0, 6.0), Obstacle.cylinder((30.0, -4.0, 0.0), 2.0, 6.0))
    sc = Scene((0.0, 0.0, 1.0), (45.0, 0.0, 1.0), obs, ((-5, -20, 0), (50, 20, 20)), UAV(), Planner())
    p = afm.plan(sc, device=device)
    assert p.status == Status.reached
    assert np.abs(p.points[:, 1]).max() < 1e-4


def endpoint(sc, step, t_end, device, integrator):
    tr = afm.trace(sc, [sc.start], device=device, integrator=integrator, step=step,
                   max_steps=int(round(t_end / step)), goal_tolerance=1e-3)
    assert tr.status[0] == Status.max_steps and tr.projected[0] == 0
    return tr.points[0, tr.count[0] - 1].astype(np.float64)


@pytest.mark.parametrize("integrator,order", [("rk4", 4.0), ("euler", 1.0)])
def test_integrator_order(device, integrator, order):
    # a smooth stretch of flow bending around one sphere (λ0 large: no saturation kink)
    sc = Scene((0.0, 1.5, 1.0), (40.0, 0.0, 1.0), (Obstacle.sphere((15.0, 0.0, 0.0), 4.0),),
               ((-5, -20, -20), (45, 20, 20)), UAV(speed=1.0, safety_radius=1.0), Planner(lambda0=1.0))
    t_end = 12.8
    # the reference is RK4 at a step where its error is below float32 round-off (~1e-5 m)
    truth = endpoint(sc, 0.1, t_end, device, "rk4")
    steps = [3.2, 2.56, 1.6, 1.28] if integrator == "rk4" else [0.4, 0.2, 0.1]
    errs = [np.linalg.norm(endpoint(sc, h, t_end, device, integrator) - truth) for h in steps]
    slope = np.polyfit(np.log(steps), np.log(errs), 1)[0]
    assert abs(slope - order) < 0.75, (errs, slope)


def test_seed_inside_obstacle_or_outside_bounds(device, table1):
    tr = afm.trace(table1, [[20.0, 20.0, 1.0], [6.0, 9.0, 5.3], [100.0, 0.0, 1.0], list(table1.start)], device=device)
    assert tr.status.tolist()[:3] == [Status.collided, Status.collided, Status.out_of_bounds]
    assert tr.count.tolist()[:3] == [1, 1, 1]
    assert tr.status[3] == Status.reached
    assert "obstacle 4" in tr.message(0)


def test_unknown_integrator_lists_valid_names(table1):
    with pytest.raises(ValueError, match="euler, rk4"):
        afm.trace(table1, [table1.start], integrator="midpoint")
    with pytest.raises(ValueError, match=r"\(N, 3\) for 'seeds'"):
        afm.trace(table1, [[1.0, 2.0]])


def check_truthful(sc: Scene, tr, i: int):
    """Each path's status is borne out by its own points."""
    n = int(tr.count[i])
    pts = tr.points[i, :n].astype(np.float64)
    st = Status(int(tr.status[i]))
    goal = np.asarray(sc.goal)
    step = sc.uav.speed * sc.planner.step * 3.0  # a step can be longer where v_d > C
    if st == Status.reached:
        assert np.allclose(pts[-1], goal, atol=1e-5)
    elif st == Status.max_steps:
        assert n - 1 == tr.max_steps
    elif st == Status.stalled:
        w = tr.stall_window
        assert (n - 1) % w == 0
        d = np.linalg.norm(pts - goal, axis=1)
        assert d[-1 - w] - d[-1] < tr.stall_progress + 1e-4
    elif st == Status.out_of_bounds:
        lo, hi = map(np.asarray, sc.bounds)
        assert np.minimum(pts[-1] - lo, hi - pts[-1]).min() < step
    elif st == Status.collided:
        k = int(tr.info[i])
        assert 0 <= k < len(sc.obstacles)
        c = ref.closest_points(pts[-1:], sc.obstacles[k].row())
        assert c["dist"][0] - sc.uav.safety_radius < step
    else:
        raise AssertionError(f"path {i} ended {st.name}")


def check_outside(sc: Scene, tr, label: str) -> np.ndarray:
    """Path 0's points (float64): finite, none inside an obstacle (Γ ≥ 1), status truthful."""
    n = int(tr.count[0])
    pts = tr.points[0, :n].astype(np.float64)
    assert np.isfinite(pts).all()
    gam = np.stack([ref.gamma(pts, r) for r in sc.obstacle_rows], axis=1)
    assert (gam >= 1.0).all(), f"{label}: a point inside an obstacle"
    check_truthful(sc, tr, 0)
    return pts


def test_min_clearance_is_the_least_along_the_path(device, rng):
    """The reported min_clearance ("afm": the steps' own solves; "ifds": the kernels/trace.py
    least-clearance passes after tracing, coarse to fine, solving only below the least found) equals
    the least clearance D* - D0 over the path's sampled points by the kernel's own distances,
    and the float64 one to within the solver's 1e-3 of D*. "ifds" traces several seeds per
    scene (paths of every length: short ones, and more than one block of each pass)."""
    checked = 0
    for j in range(6):
        sc = generate.random_scene(rng, int(rng.integers(7, 13)), planner=Planner(max_steps=150))
        lo, hi = (np.asarray(b) for b in sc.bounds)
        for form in ("ifds", "afm"):
            seeds = np.vstack([sc.start, rng.uniform(lo, hi, size=(5, 3))]) if form == "ifds" else [sc.start]
            tr = afm.trace(sc, seeds, formulation=form, device=device)
            for i in range(len(seeds)):
                if tr.nonconverged[i]:
                    continue  # a solve that reported no convergence gives only the best distance found
                n = int(tr.count[i])
                if Status(int(tr.status[i])) == Status.reached:
                    n -= 1  # the goal itself is appended, not sampled
                pts = tr.points[i, :n].astype(np.float64)
                # against the kernel's own distances at those points (the solver's accuracy against
                # the float64 reference is test_geometry's); the tracer solved warm or cold
                own = afm.closest_points(pts, sc, device=device)
                want = float(own.signed.min()) - sc.uav.safety_radius
                got = float(tr.min_clearance[i])
                assert abs(got - want) <= 1e-3 + 1e-4 * abs(want), f"scene {j} {form} seed {i}: {got} vs {want}"
                want64 = min(float(ref.closest_points(pts, r)["signed"].min()) for r in sc.obstacle_rows) - sc.uav.safety_radius
                assert abs(got - want64) <= 1e-3 * (abs(want64) + sc.uav.safety_radius) + 2e-3, \
                    f"scene {j} {form} seed {i}: {got} vs {want64}"
                checked += 1
    assert checked >= 30, checked


def test_random_scenes_never_enter_obstacles(rng):
    """500 random scenes of 7-20 mixed obstacles, both formulations, on the CPU."""
    counts = {}
    shell_checked = 0
    for j in range(500):
        sc = generate.random_scene(rng, int(rng.integers(7, 21)), planner=Planner(max_steps=250))
        rows = sc.obstacle_rows
        for form in ("afm", "ifds"):
            tr = afm.trace(sc, [sc.start], formulation=form)
            pts = check_outside(sc, tr, f"scene {j} {form}")
            counts[(form, Status(int(tr.status[0])).name)] = counts.get((form, Status(int(tr.status[0])).name), 0) + 1
            if j < 25:  # the shell itself, against the float64 distance, on a subset
                for r in rows:
                    c = ref.closest_points(pts, r)
                    assert (c["signed"] > sc.uav.safety_radius).all()
                shell_checked += 1
    print(counts)
    assert shell_checked == 50
    assert counts.get(("afm", "reached"), 0) > 250 and counts.get(("ifds", "reached"), 0) > 250


def test_long_steps_never_pass_through_an_obstacle(device, rng):
    """Steps of 4 m (C = 2 m/s, Δt = 2 s, D0 = 0.5 m) across random scenes: no segment between
    accepted points enters an obstacle's body (Γ < 1 at 20 points along it). A step that
    landed inside a cone used to be projected out on its far side (2 m deep, status reached)."""
    t = (np.arange(1, 21) / 21)[None, :, None]
    segments = 0
    for j in range(6):
        sc = generate.random_scene(rng, 10, uav=UAV(2.0, 0.5), planner=Planner(step=2.0, max_steps=100))
        seeds = sc.start + rng.uniform(-1.0, 1.0, (30, 3)) * [0.0, 20.0, 4.0]
        seeds[:, 2] = np.clip(seeds[:, 2], 0.3, 8.0)
        for form in ("afm", "ifds"):
            tr = afm.trace(sc, seeds, formulation=form, device=device)
            for i in range(len(seeds)):
                pts = tr.points[i, : int(tr.count[i])].astype(np.float64)
                if len(pts) < 2:
                    continue
                q = (pts[:-1, None] * (1 - t) + pts[1:, None] * t).reshape(-1, 3)
                for k, o in enumerate(sc.obstacles):
                    inside = ref.gamma(q, o.row()) < 1.0
                    assert not inside.any(), f"scene {j} {form} path {i}: a step passes through obstacle {k + 1}"
                segments += len(pts) - 1
    assert segments > 5000


POLE_SCENE = [('cylinder', [12.1505, 34.2885, 0.0], [2.8188, 2.8188, 5.358], [1.0, 1.0, 10.0], 0.0), ('cylinder', [31.7292, 29.152, 0.0], [2.4598, 2.4598, 3.4784], [1.0, 1.0, 4.0], 0.0), ('ellipsoid', [29.3961, 12.5156, 0.0], [4.6763, 2.6942, 3.4397], [1.0, 1.0, 1.0], 0.0), ('ellipsoid', [25.617, 32.9985, 0.0], [3.3218, 4.1649, 3.3452], [1.0, 1.0, 1.0], 0.0), ('ellipsoid', [18.9453, 16.4652, 0.0], [4.2397, 1.7743, 2.3902], [1.0, 1.0, 1.0], 0.0), ('ellipsoid', [8.597, 27.9989, 0.0], [3.4088, 2.8819, 4.1434], [1.0, 1.0, 1.0], 0.0), ('cylinder', [21.3291, 18.1891, 0.0], [3.6678, 3.6678, 7.0397], [1.0, 1.0, 4.0], 0.0), ('truncated_cone', [10.6646, 9.1554, 0.0], [2.23, 2.23, 6.6867], [1.0, 1.0, 10.0], -0.15058018975155124), ('cone', [7.0741, 30.0917, 0.0], [4.5428, 1.8838, 5.534], [1.0, 1.0, 0.4833], 0.0), ('cylinder', [11.1903, 8.9887, 0.0], [1.6527, 1.6527, 5.2597], [1.0, 1.0, 4.0], 0.0)]


def test_warm_solves_leave_chart_s_poles(device):
    """An "ifds" path with D0 = 3 m sliding over an ellipsoid's top (a = 4.68, b = 2.69, c =
    3.44: the point 2.95 m above the pole, beyond the pole's curvature radius along y): a warm
    solve slid onto chart S's pole (w = 1, where the azimuth is arbitrary) and, its probes
    0.28 of r off the pole at azimuths 90° apart, stayed there converged: the next point was
    accepted 3.5 cm inside the shell and the path reported reached."""
    obs = tuple(Obstacle(s, tuple(c), tuple(a), tuple(e), k) for s, c, a, e, k in POLE_SCENE)
    sc = Scene((0.0, 14.525, 1.4736), (40.0, 17.3378, 4.2039), obs, ((-30, -30, -15), (70, 70, 25)), UAV(1.0, 3.0),
               Planner(formulation="ifds", step=0.5, max_steps=800))
    tr = afm.trace(sc, [[5.5478, 14.8809, 1.4837]], device=device)
    pts = tr.points[0, : int(tr.count[0])].astype(np.float64)
    assert tr.min_clearance[0] > 0.0
    for o in obs:
        assert (ref.closest_points(pts, o.row())["signed"] > sc.uav.safety_radius).all()


def test_least_clearance_list_grows(device, rng, monkeypatch):
    """A pass that lists more solves than the list holds runs again with room: the same least
    clearances as with room from the start."""
    import afm.paths as ap

    sc = generate.random_scene(rng, 10, planner=Planner(max_steps=150, formulation="ifds"))
    lo, hi = (np.asarray(b) for b in sc.bounds)
    seeds = np.vstack([sc.start, rng.uniform(lo, hi, size=(15, 3))])
    runs = []
    for room in (ap.CLEARANCE_ITEMS, 1):
        monkeypatch.setattr(ap, "CLEARANCE_ITEMS", room)
        job = ap.prepare_batch(sc, seeds, [(sc.planner, sc.uav.safety_radius)], np.zeros(len(seeds), np.int32),
                               integrator="euler", step=sc.planner.step, max_steps=150,
                               goal_tolerance=sc.planner.goal_tolerance, device=device)
        job.launch()
        runs.append((job.result(), job._items.shape[0]))
    (a, _), (b, grown) = runs
    assert grown > len(seeds), "the list never ran short"
    if device == "cpu":
        assert np.array_equal(a.min_clearance, b.min_clearance)
        assert np.array_equal(a.nonconverged, b.nonconverged)
    else:  # the solves' order (atomics) may differ, the least they reach not
        assert np.allclose(a.min_clearance, b.min_clearance, rtol=0, atol=1e-5)


def test_stepped_tracer_steps_per_launch(device, rng):
    """The stepped tracer's paths do not depend on how many steps step_light takes per launch
    (afm.paths.LIGHT_STEPS; 1, 3 and 8 here): bit for bit on the CPU, to 1 mm on a GPU."""
    from afm.paths import prepare_batch

    sc = generate.random_scene(rng, int(rng.integers(5, 9)), planner=Planner(max_steps=200, formulation="ifds"))
    lo, hi = (np.asarray(b) for b in sc.bounds)
    seeds = np.vstack([sc.start, rng.uniform(lo, hi, size=(31, 3))])
    cap = 61  # paths of every status, some ended by the cap in the middle of a launch's steps
    out = []
    for light in (1, 3, 8):
        job = prepare_batch(sc, seeds, [(sc.planner, sc.uav.safety_radius)], np.zeros(len(seeds), np.int32),
                            integrator="euler", step=sc.planner.step, max_steps=cap,
                            goal_tolerance=sc.planner.goal_tolerance, device=device, stepped=True)
        job.light_steps = light
        job.launch()
        out.append(job.result())
    a = out[0]
    assert (a.status == Status.max_steps).any() and (a.count <= cap + 2).all()
    for b in out[1:]:
        if device == "cpu":
            for name in ("status", "count", "points", "min_clearance", "nonconverged", "projected", "info"):
                assert np.array_equal(getattr(a, name), getattr(b, name)), name
            continue
        agree = sum(int(a.status[i] == b.status[i] and a.count[i] == b.count[i]
                        and np.abs(a.points[i, :a.count[i]] - b.points[i, :a.count[i]]).max() <= 1e-3)
                    for i in range(len(seeds)))
        assert agree >= 0.95 * len(seeds), agree


@pytest.mark.parametrize("form", ["ifds", "afm"])
def test_stepped_tracer_matches_fused(device, rng, form):
    """The stepped tracer (a round of launches per step, kernels/trace.py) gives the one-launch
    tracer's paths: on the CPU bit for bit (statuses, points, least clearances, counts of
    non-converged solves and projections); on a GPU, where the kernels are separate
    compilations that may round a last bit differently (and a path that grazes a halving
    or a stall test can then end otherwise), the same statuses and points to within 1 mm
    for ≥ 95 % of paths. Scenes of up to and of more than kernels/trace.py UNROLL_TERMS
    obstacles: step_light unrolled over the obstacle table, and its loops."""
    from afm.kernels import trace as kt
    from afm.paths import prepare_batch, trace_batch

    agree = total = 0
    for j in range(4):
        k = int(rng.integers(5, kt.UNROLL_TERMS + 1)) if j % 2 == 0 else int(rng.integers(kt.UNROLL_TERMS + 1, 13))
        sc = generate.random_scene(rng, k, planner=Planner(max_steps=200, formulation=form))
        lo, hi = (np.asarray(b) for b in sc.bounds)
        seeds = np.vstack([sc.start, rng.uniform(lo, hi, size=(63, 3))])  # some inside obstacles
        job = prepare_batch(sc, seeds[:1], [(sc.planner, sc.uav.safety_radius)], np.zeros(1, np.int32),
                            integrator="euler", step=sc.planner.step, max_steps=1, goal_tolerance=1.0, device=device,
                            stepped=True)
        assert (job.light is not kt.step_light) == (len(sc.obstacles) <= kt.UNROLL_TERMS)
        a, b = (trace_batch(sc, seeds, [(sc.planner, sc.uav.safety_radius)], np.zeros(64, np.int32),
                            integrator="euler", step=sc.planner.step, max_steps=200,
                            goal_tolerance=sc.planner.goal_tolerance, device=device, stepped=st) for st in (False, True))
        if device == "cpu":
            for name in ("status", "count", "points", "times", "min_clearance", "nonconverged", "projected", "info"):
                assert np.array_equal(getattr(a, name), getattr(b, name)), f"scene {j}: {name} differs"
            continue
        for i in range(64):
            total += 1
            if a.status[i] != b.status[i] or a.count[i] != b.count[i]:
                continue
            n = int(a.count[i])
            gap = np.abs(a.points[i, :n] - b.points[i, :n]).max()
            ca, cb = min(float(a.min_clearance[i]), 1e29), min(float(b.min_clearance[i]), 1e29)
            agree += int(gap <= 1e-3 and abs(ca - cb) <= 1e-3)
    assert agree >= 0.95 * total, f"{agree} of {total} paths agree"


def test_step_major_output_is_the_same(device, rng, table1):
    """prepare_batch(step_major=True) keeps the points and times step-major on the device (a
    transposed view), prepare_batch(order=True) the paths in their seeds' Morton order: the
    same kernels on every path, so the same results bit for bit, in the seeds' order, for the
    fused tracer (on the CPU split over two launches, each a slice of the strided rows), the
    stepped one and "afm" in passes over pairs; seeds of two variants."""
    from afm.paths import prepare_batch

    lo, hi = (np.asarray(b) for b in table1.bounds)
    seeds = np.vstack([table1.start, rng.uniform(lo, hi, size=(23, 3))])
    which = rng.integers(0, 2, size=len(seeds)).astype(np.int32)
    for form, stepped, pairs in (("ifds", False, None), ("ifds", True, None), ("afm", False, None),
                                 ("afm", True, True)):
        pl = table1.replace(planner={"formulation": form}).planner
        variants = [(pl, table1.uav.safety_radius), (pl, 0.8 * table1.uav.safety_radius)]
        out = []
        for major, order in ((False, False), (True, False), (True, True), (False, True)):
            job = prepare_batch(table1, seeds, variants, which, integrator="euler", step=0.5, max_steps=150,
                                goal_tolerance=pl.goal_tolerance, device=device, starts=True, stepped=stepped,
                                pairs=pairs, threads=2, step_major=major, order=order)
            assert job.outputs["path"].is_contiguous != major
            assert (job.order is not None) == order
            job.launch()
            out.append(job.result())
        a = out[0]
        for b, what in zip(out[1:], ("step-major", "step-major, ordered", "ordered")):
            assert b.points.flags["C_CONTIGUOUS"] and b.points.shape == a.points.shape
            for name in ("status", "count", "points", "times", "min_clearance", "nonconverged", "projected", "info"):
                assert np.array_equal(getattr(a, name), getattr(b, name)), \
                    f"{form}, stepped {stepped}, {what}: {name} differs"
    for name in ("step_major", "order"):
        with pytest.raises(ValueError, match=name):
            prepare_batch(table1, seeds, [(table1.planner, table1.uav.safety_radius)], np.zeros(len(seeds), np.int32),
                          integrator="euler", step=0.5, max_steps=150, goal_tolerance=1.0, device=device, **{name: 1})


def test_stepped_defaults(device, table1, monkeypatch):
    """prepare_batch's defaults where the tracing is stepped on CUDA: the paths held step-major
    and in their seeds' Morton order for "afm" (not "ifds") and, from STEP_START_POINTS seed-steps, start tables of STEP_START_NODES per axis for
    starts True (and "auto") where they fit START_MAX_BYTES; elsewhere path by path and
    START_NODES; a number of nodes asked for is kept."""
    import afm.paths as ap
    from afm.starts import START_NODES, STEP_START_NODES, table_bytes

    seeds = np.asarray([table1.start])
    kw = dict(integrator="euler", step=0.5, max_steps=20, goal_tolerance=table1.planner.goal_tolerance, device=device)
    variants = [(table1.planner, table1.uav.safety_radius)]
    cuda = device != "cpu"

    def nodes(**extra) -> int:
        job = ap.prepare_batch(table1, seeds, variants, np.zeros(1, np.int32), **{"starts": True, **kw, **extra})
        return job.start_info.n

    assert nodes(stepped=True) == START_NODES  # 20 seed-steps: the coarser tables build sooner
    monkeypatch.setattr(ap, "STEP_START_POINTS", 20)
    for stepped in (True, False):
        job = ap.prepare_batch(table1, seeds, variants, np.zeros(1, np.int32), starts=True, stepped=stepped, **kw)
        assert job.outputs["path"].is_contiguous != (stepped and cuda)
        assert (job.order is not None) == (stepped and cuda)
        assert job.start_info.n == (STEP_START_NODES if stepped and cuda else START_NODES)
    assert nodes(stepped=True, starts=20) == 20
    ifds = [(table1.replace(planner={"formulation": "ifds"}).planner, table1.uav.safety_radius)]
    job = ap.prepare_batch(table1, seeds, ifds, np.zeros(1, np.int32), stepped=True, **kw)
    assert job.outputs["path"].is_contiguous and job.order is None
    assert nodes(stepped=True, max_steps=19) == START_NODES
    monkeypatch.setattr(ap, "START_MAX_BYTES", table_bytes(table1.obstacle_rows, STEP_START_NODES) - 1)
    assert nodes(stepped=True) == START_NODES


LONG_STEP = 6.0  # m: Euler steps that often end inside a shell (random scenes of 60 × 60 × 12 m)


def test_stepped_pairs_trace_the_fused_paths(device, rng, monkeypatch):
    """"afm" stepped in passes over pairs (kernels/trace_pairs.py: the solves one thread per
    (obstacle, path), then the combination per path) gives the fused tracer's paths, in
    random scenes of up to UNROLL_MAX_TERMS obstacles of every shape: on the CPU bit for bit
    (the same solves from the same starts); on a GPU (other compilations, a last bit may round
    otherwise) the same status and points within 1 mm for >= 95 % of paths. Each accepted
    Euler step is Δt times the float64 reference field at its start, and every point lies
    outside every obstacle. The pairs of mixed cells run through step_lean_pairs (on the CPU
    too, where they are counted: among those compared), and on the CPU some paths wait a
    round for closest_any and, in the last scene, traced with steps of LONG_STEP, some are
    handed to the fused step (both counted)."""
    import warp as wp

    from afm.field import UNROLL_MAX_TERMS
    from afm.paths import prepare_batch

    agree = total = 0
    errs = []
    mixed, waits, handed = [], [], []  # CPU: pairs in mixed cells and for closest_any, hand-offs, per round
    launch = wp.launch

    def counting(kernel, *args, **kw):
        launch(kernel, *args, **kw)
        if kernel.key == "step_tail_pairs" and device == "cpu":
            last = counting.job.pairs.last_counts.numpy()
            mixed.append(int(last[1:].sum()))
            waits.append(int(last[0]))
            handed.append(int(counting.job._stepped_buffers()[2].numpy()[1]))  # this round's (LIST_FULL)

    monkeypatch.setattr(wp, "launch", counting)
    for j in range(5):
        sc = None
        while sc is None or all(o.shape == "sphere" for o in sc.obstacles):  # spheres alone: no pairs to solve
            sc = generate.random_scene(rng, int(rng.integers(3, UNROLL_MAX_TERMS + 1)),
                                       planner=Planner(max_steps=150, formulation="afm"))
        lo, hi = (np.asarray(b) for b in sc.bounds)
        seeds = np.vstack([sc.start, rng.uniform(lo, hi, size=(31, 3))])  # some inside obstacles
        step = LONG_STEP if j == 4 else sc.planner.step  # long steps end inside shells: hand-offs
        out = {}
        for pairs in (None, False):
            job = prepare_batch(sc, seeds, [(sc.planner, sc.uav.safety_radius)], np.zeros(len(seeds), np.int32),
                                integrator="euler", step=step, max_steps=150,
                                goal_tolerance=sc.planner.goal_tolerance, device=device, starts=True,
                                stepped=pairs is None, pairs=pairs)
            assert (job.pairs is not None) == (pairs is None)
            if job.pairs is not None:
                assert job.pairs.lean == (device != "cpu")
                job.pairs.lean = True  # on the CPU too: its solves compared with the fused ones
            counting.job = job
            job.launch()
            out[pairs] = job.result()
        a, b = out[None], out[False]
        pl = sc.planner
        for i in range(len(seeds)):
            n = int(a.count[i])
            gam = np.stack([ref.gamma(a.points[i, :n].astype(np.float64), r) for r in sc.obstacle_rows], axis=1)
            assert a.status[i] == Status.collided or (gam >= 1.0).all(), f"scene {j} seed {i}: inside"
            total += 1
            if a.status[i] == b.status[i] and a.count[i] == b.count[i]:
                agree += int(np.abs(a.points[i, :n] - b.points[i, :n]).max() <= 1e-3)
            if device == "cpu":
                for name in ("status", "count", "points", "times", "min_clearance", "nonconverged", "projected", "info"):
                    assert np.array_equal(getattr(a, name)[i], getattr(b, name)[i]), f"scene {j} seed {i}: {name}"
            if j < 4 and a.projected[i] == 0 and a.status[i] in (Status.max_steps, Status.reached) and n > 3:
                p = a.points[i, :n - 2].astype(np.float64)  # steps of a full Δt (the last may end at the goal)
                v = ref.velocity(p, sc.obstacle_rows, np.asarray(sc.goal), speed=sc.uav.speed, d0=sc.uav.safety_radius,
                                 rho0=pl.rho0, sigma0=pl.sigma0, lambda0=pl.lambda0)
                step = a.points[i, 1:n - 1].astype(np.float64) - p
                errs.append(np.linalg.norm(step / pl.step - v, axis=1) / sc.uav.speed)
    assert agree >= 0.95 * total, f"{agree} of {total} paths agree"
    assert device != "cpu" or sum(mixed) > 0, "no pair in a cell of mixed answers"
    assert device != "cpu" or sum(waits) > 0, "no path waited for closest_any"
    assert device != "cpu" or sum(handed) > 0, "no path handed to the fused step"
    errs = np.concatenate(errs)
    assert errs.size > 500
    # float32 steps against float64: the point's own rounding (1e-7 of ~40 m over Δt) and the
    # field's (1e-4 C at 99 % of points, test_field)
    assert np.quantile(errs, 0.99) <= 2e-4, np.quantile(errs, 0.99)


def test_stepped_pairs_blocks_change_little(device, table1, rng, monkeypatch):
    """On a GPU the passes over pairs launch in blocks of PAIR_BLOCK threads, their solves and
    combination within PAIR_REGISTERS and COMBINE_REGISTERS: the paths are within 1 mm of
    those of Warp's default blocks without register caps (another compilation, where a last
    bit may round otherwise) for >= 95 % of paths, seeds in the Table 1 scene's bounds (some inside
    obstacles); launched one by one instead of through the graph, or with the listed pairs
    over fewer threads, bit for bit the same."""
    import warp as wp

    from afm.paths import COMBINE_REGISTERS, PAIR_BLOCK, PAIR_REGISTERS, prepare_batch

    if device == "cpu":
        pytest.skip("blocks are CUDA's: a CPU launch runs its threads in turn")
    blocks = set()  # the block sizes of the launches over pairs
    launch = wp.launch

    def recording(kernel, *args, **kw):
        if kernel.key.startswith(("step_pairs", "step_combine")):
            blocks.add(kw.get("block_dim"))
        return launch(kernel, *args, **kw)

    monkeypatch.setattr(wp, "launch", recording)
    sc = table1
    lo, hi = (np.asarray(b) for b in sc.bounds)
    seeds = np.vstack([sc.start, rng.uniform(lo, hi, size=(511, 3))])
    out = {}
    for block in (PAIR_BLOCK, None):
        job = prepare_batch(sc, seeds, [(sc.planner, sc.uav.safety_radius)], np.zeros(len(seeds), np.int32),
                            integrator="euler", step=0.2, max_steps=300, goal_tolerance=sc.planner.goal_tolerance,
                            device=device, starts=True, stepped=True, pairs=True)
        assert job.pairs.block == PAIR_BLOCK
        assert (job.pairs.registers, job.pairs.combine_registers) == (PAIR_REGISTERS, COMBINE_REGISTERS)
        job.pairs.block = block
        if block is None:  # and no register caps
            job.pairs.registers = job.pairs.combine_registers = None
        blocks.clear()
        job.launch()
        assert blocks == {block}, blocks
        out[block] = job.result()
    a, c = out[PAIR_BLOCK], out[None]
    # launched one by one instead of through the graph (TraceLaunch.graph = False, as
    # benchmarks/trace_kernels.py profiles): the same kernels, the same paths bit for bit
    job = prepare_batch(sc, seeds, [(sc.planner, sc.uav.safety_radius)], np.zeros(len(seeds), np.int32),
                        integrator="euler", step=0.2, max_steps=300, goal_tolerance=sc.planner.goal_tolerance,
                        device=device, starts=True, stepped=True, pairs=True)
    with pytest.raises(ValueError, match="after_step needs graph = False"):
        job._launch_stepped(after_step=lambda: None)
    job.graph = False
    steps = []
    job._launch_stepped(after_step=lambda: steps.append(1))
    job.least_clearance()
    b = job.result()
    assert len(steps) >= int(b.count.max()) - 1
    # the listed pairs (and the fused steps) over 100 threads (each takes several): the same
    # paths bit for bit
    job = prepare_batch(sc, seeds, [(sc.planner, sc.uav.safety_radius)], np.zeros(len(seeds), np.int32),
                        integrator="euler", step=0.2, max_steps=300, goal_tolerance=sc.planner.goal_tolerance,
                        device=device, starts=True, stepped=True, pairs=True)
    job.pairs.listed_threads = 100
    job.launch()
    d = job.result()
    for name in ("status", "count", "points", "times", "min_clearance", "nonconverged", "projected", "info"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
        assert np.array_equal(getattr(a, name), getattr(d, name)), name
    same = (a.status == c.status) & (a.count == c.count)
    close = [same[i] and np.abs(a.points[i, :a.count[i]] - c.points[i, :a.count[i]]).max() <= 1e-3
             for i in range(len(seeds))]
    assert np.mean(close) >= 0.95, np.mean(close)


def test_stepped_pairs_errors(device, table1, monkeypatch):
    """pairs=True where the passes over pairs do not apply (also a scene of spheres alone,
    where the default steps per path instead), a pairs that is not a switch, and
    StepPairs.listed_threads or a register cap that is not a positive int, an odd STEP_CHUNK:
    one clear error each, the last two before any launch."""
    import afm.paths as ap
    from afm.paths import prepare_batch

    sc = table1
    kw = dict(integrator="euler", step=0.5, max_steps=5, goal_tolerance=1.0, device=device, starts=8)
    seeds = np.asarray([sc.start])
    afm_pl = sc.replace(planner={"formulation": "afm"}).planner
    ifds = sc.replace(planner={"formulation": "ifds"}).planner
    for variants, extra, why in (([(ifds, 1.0)], {}, "not \"afm\""), ([(afm_pl, 1.0)], {"stepped": False}, "not stepped"),
                                 ([(afm_pl, 1.0)], {"starts": False}, "no start tables")):
        with pytest.raises(ValueError, match=why):
            prepare_batch(sc, seeds, variants, np.zeros(1, np.int32), pairs=True, **{**kw, "stepped": True, **extra})
    with pytest.raises(ValueError, match="pairs="):
        prepare_batch(sc, seeds, [(afm_pl, 1.0)], np.zeros(1, np.int32), pairs="yes", **kw)
    balls = sc.replace(obstacles=sc.obstacles[:4])  # Table 1's spheres
    assert all(o.shape == "sphere" for o in balls.obstacles)
    with pytest.raises(ValueError, match="every obstacle is a sphere"):
        prepare_batch(balls, seeds, [(afm_pl, 1.0)], np.zeros(1, np.int32), pairs=True, stepped=True, **kw)
    job = prepare_batch(balls, seeds, [(afm_pl, 1.0)], np.zeros(1, np.int32), stepped=True, **kw)
    job.launch()
    assert job.pairs is None and job.result().count[0] == 6
    job = prepare_batch(sc, seeds, [(afm_pl, 1.0)], np.zeros(1, np.int32), pairs=True, stepped=True, **kw)
    for name, bad, why in (("listed_threads", 0, "must be a positive int"), ("listed_threads", 2.5, "must be"),
                           ("registers", -1, "must be"), ("registers", {1: 80.0}, "must be"),
                           ("registers", {"revolution": 80}, "kinds must be"), ("combine_registers", True, "must be")):
        good = getattr(job.pairs, name)
        setattr(job.pairs, name, bad)
        with pytest.raises(ValueError, match=f"StepPairs.{name}:? {why}"):
            job.launch()
        assert job._store is None  # nothing launched: no buffers made yet
        setattr(job.pairs, name, good)
    monkeypatch.setattr(ap, "STEP_CHUNK", 31)  # rounds per launch: the lists alternate by round
    with pytest.raises(ValueError, match="STEP_CHUNK must be even"):
        job.launch()
    assert job._store is None
    monkeypatch.undo()
    job.launch()
    assert job.pairs is not None and job.result().count[0] == 6


def test_cpu_threads_trace_the_same_paths(rng):
    """The one-launch tracer split over concurrent CPU launches (prepare_batch threads): the
    paths of one thread bit for bit, for both formulations and several variants (seeds inside
    obstacles too); threads that is not an integer >= 1: one clear error."""
    from afm.paths import prepare_batch

    sc = generate.random_scene(rng, int(rng.integers(4, 12)), planner=Planner(max_steps=120))
    n = 23
    lo, hi = (np.asarray(b) for b in sc.bounds)
    seeds = np.vstack([sc.start, rng.uniform(lo, hi, size=(n - 1, 3))])
    variants = [(sc.replace(planner={"formulation": f, "lambda0": lam}).planner, sc.uav.safety_radius)
                for f in ("afm", "ifds") for lam in (0.1, 0.4)]
    which = rng.integers(0, len(variants), n).astype(np.int32)
    kw = dict(integrator="euler", step=0.5, max_steps=120, goal_tolerance=0.5, device="cpu", starts=8)
    one = prepare_batch(sc, seeds, variants, which, threads=1, **kw)
    one.launch()
    a = one.result()
    for threads in (2, 5, 64):
        job = prepare_batch(sc, seeds, variants, which, threads=threads, **kw)
        job.launch()
        b = job.result()
        for name in ("points", "times", "count", "status", "min_clearance", "nonconverged", "projected"):
            assert np.array_equal(getattr(a, name), getattr(b, name)), (threads, name)
    for bad in (0, -1, 1.5, True, "2"):
        with pytest.raises(ValueError, match="threads="):
            prepare_batch(sc, seeds, variants, which, threads=bad, **kw)


def test_cpu_threads_from_the_environment(monkeypatch):
    """AFM_CPU_THREADS sets the concurrent CPU launches (a study's Dask workers get their
    share this way); unset, one per core; anything but an integer >= 1: one clear error."""
    import os

    from afm.device import THREADS_ENV, cpu_threads

    monkeypatch.delenv(THREADS_ENV, raising=False)
    assert cpu_threads() == (os.cpu_count() or 1)
    monkeypatch.setenv(THREADS_ENV, "3")
    assert cpu_threads() == 3
    for bad in ("0", "-2", "two", "1.5"):
        monkeypatch.setenv(THREADS_ENV, bad)
        with pytest.raises(ValueError, match=THREADS_ENV):
            cpu_threads()


def test_start_tables_trace_the_same_paths(device, rng):
    """"afm" tracing with start tables (afm/paths.py prepare_batch; by default from
    START_AUTO_POINTS evaluations) keeps every point outside the obstacles, ends as often at
    the goal, and follows the paths traced without them (both solves end within the
    solver's tolerance: the same status and points within 1 cm for ≥ 90 % of the paths), in
    random scenes of every shape; a small trace builds no tables by default."""
    from afm.paths import prepare_batch

    same = total = 0
    reached = {True: 0, False: 0}
    for j in range(6):
        sc = generate.random_scene(rng, int(rng.integers(5, 13)), planner=Planner(max_steps=250, formulation="afm"))
        lo, hi = (np.asarray(b) for b in sc.bounds)
        seeds = np.vstack([sc.start, rng.uniform(lo, hi, size=(23, 3))])
        out = {st: afm.trace(sc, seeds, device=device, starts=st) for st in (True, False)}
        for i in range(len(seeds)):
            gam = np.stack([ref.gamma(out[True].points[i, :int(out[True].count[i])].astype(np.float64), r)
                            for r in sc.obstacle_rows], axis=1)
            assert out[True].status[i] == Status.collided or (gam >= 1.0).all(), f"scene {j} seed {i}: inside"
            for st in (True, False):
                reached[st] += int(out[st].status[i] == Status.reached)
            total += 1
            a, b = out[True], out[False]
            if a.status[i] == b.status[i] and a.count[i] == b.count[i]:
                n = int(a.count[i])
                same += int(np.abs(a.points[i, :n] - b.points[i, :n]).max() <= 1e-2)
    assert same >= 0.9 * total, f"{same} of {total} paths agree"
    assert abs(reached[True] - reached[False]) <= 0.05 * total, reached
    job = prepare_batch(sc, seeds, [(sc.planner, sc.uav.safety_radius)], np.zeros(len(seeds), np.int32),
                        integrator="euler", step=sc.planner.step, max_steps=10, goal_tolerance=1.0, device=device)
    assert job.start_info is None  # 24 × 10 evaluations: "auto" builds none
    job = prepare_batch(sc, seeds, [(sc.planner, sc.uav.safety_radius)], np.zeros(len(seeds), np.int32),
                        integrator="euler", step=sc.planner.step, max_steps=10, goal_tolerance=1.0, device=device,
                        starts=8)
    assert job.start_info is not None and job.start_info.n == 8  # nodes per axis, as afm.Field takes them
    with pytest.raises(ValueError, match="starts="):
        afm.trace(sc, seeds, device=device, starts="yes")
