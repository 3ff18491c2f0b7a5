"""Mesh obstacles: distances against the analytic sphere and trimesh, the sign methods, the
field beside superquadrics, the shipped city and terrain, a million triangles, bad files."""

import os
import re
import time
import warnings

import numpy as np
import pytest
import trimesh

import afm
from afm import meshgen, reference as ref
from afm.mesh import MeshObstacle, load_mesh, mesh_closest_points
from afm.paths import Status
from afm.scene import Obstacle, Planner, Scene, SceneError, UAV, load_scene, scene_from_dict

from conftest import SCENES

# trimesh's proximity queries need scipy and rtree (the "test" extra)
pytest.importorskip("scipy")
pytest.importorskip("rtree")

F32_TOL = 2e-5  # relative float32 tolerance of the kernels' distances (× the mesh size)


def icosphere(center, radius, subdivisions=4):
    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    m.apply_translation(center)
    return m


def mesh_of(tm, **kw):
    return MeshObstacle.from_arrays(tm.vertices, tm.faces, **kw)


@pytest.fixture(scope="module")
def city():
    return load_scene(os.path.join(SCENES, "city.toml"))


@pytest.fixture(scope="module")
def terrain():
    return load_scene(os.path.join(SCENES, "terrain.toml"))


# --- distances -------------------------------------------------------------------------


def test_icosphere_distances_within_1_percent_of_the_sphere(device, rng):
    c, r = np.array([3.0, -2.0, 1.0]), 5.0
    m = mesh_of(icosphere(c, r))
    assert m.watertight and m.sign_method == "winding_number"
    pts = c + rng.uniform(-3 * r, 3 * r, size=(4000, 3))
    res = mesh_closest_points(pts, [m], device=device)
    exact = np.linalg.norm(pts - c, axis=1) - r
    err = np.abs(res.signed[:, 0] - exact)
    # the facets lie inside the sphere by at most 0.11% of r (subdivision 4)
    assert err.max() <= 0.0012 * r  # everywhere: well within 1% of the radius
    far = np.abs(exact) >= 0.2 * r
    assert (err[far] <= 0.01 * np.abs(exact[far])).all()  # and 1% of the distance itself
    clear = np.abs(exact) > 0.01 * r
    assert np.array_equal(res.inside[clear, 0], exact[clear] < 0)
    radial = (pts - c) / np.linalg.norm(pts - c, axis=1)[:, None]
    # the normal of a facet (subdivision 4: facets span ~0.04 rad) is near the radial one
    assert np.abs(np.sum(res.normal[far, 0] * radial[far], axis=1) - 1).max() < 3e-3


def trimesh_reference(tm, pts):
    """Closest points, distances and signed distances (negative inside) from trimesh, float64."""
    q, d, _ = trimesh.proximity.closest_point(tm, pts)
    s = -trimesh.proximity.signed_distance(tm, pts)  # trimesh: positive inside
    return q, d, s


def shipped_meshes():
    city = load_mesh(os.path.join(SCENES, "meshes", "city.glb"))
    ter = load_mesh(os.path.join(SCENES, "meshes", "terrain.ply"))
    torus = trimesh.creation.torus(major_radius=4.0, minor_radius=1.5, major_sections=48, minor_sections=24)
    return {"city": city, "terrain": ter, "torus": mesh_of(torus, name="torus")}


@pytest.mark.parametrize("which", ["city", "terrain", "torus"])
def test_kernels_match_trimesh_reference(device, rng, which):
    m = shipped_meshes()[which]
    tm = m.to_trimesh()
    lo, hi = m.bounds
    span = hi - lo
    pts = rng.uniform(lo - 0.2 * span, hi + 0.2 * span, size=(400, 3))
    # and points near the surface, where signs and normals are delicate
    near = tm.sample(200, seed=int(rng.integers(1 << 31)))
    pts = np.concatenate([pts, near + rng.normal(scale=0.02 * span.max(), size=near.shape)])
    q_ref, d_ref, s_ref = trimesh_reference(tm, pts)
    res = mesh_closest_points(pts, [m], device=device)
    tol = F32_TOL * float(span.max()) + 1e-6
    assert np.abs(res.dist[:, 0] - d_ref).max() <= tol
    assert np.abs(np.linalg.norm(pts - res.q[:, 0], axis=1) - d_ref).max() <= tol  # Q* at the distance
    on = trimesh.proximity.closest_point(tm, res.q[:, 0])[1]
    assert on.max() <= tol  # and on the mesh
    sure = np.abs(s_ref) > 10 * tol
    assert np.array_equal(np.sign(res.signed[sure, 0]), np.sign(s_ref[sure]))
    # the normal points from Q* to the point outside, from the point to Q* inside
    away = d_ref > 10 * tol
    expect = (pts - res.q[:, 0])[away] / res.dist[away, 0][:, None] * np.sign(res.signed[away, 0])[:, None]
    assert np.abs(res.normal[away, 0] - expect).max() < 1e-3
    f = res.fu[:, 0]
    assert np.abs(f[:, 2]).max() == 0.0  # horizontal
    assert np.abs(np.sum(f * res.normal[:, 0], axis=1)).max() < 1e-5  # ⟂ n
    nz = np.linalg.norm(f, axis=1) > 0
    assert np.abs(np.linalg.norm(f[nz], axis=1) - 1).max() < 1e-5


def test_tangent_is_zero_where_the_normal_is_vertical(device):
    m = mesh_of(trimesh.creation.box(extents=(10.0, 10.0, 4.0)))
    res = mesh_closest_points([[1.0, -2.0, 5.0], [0.0, 0.0, -6.0], [9.0, 0.0, 0.0]], [m], device=device)
    assert np.array_equal(res.normal[:2, 0], [[0, 0, 1], [0, 0, -1]])  # exact: the face normal
    assert np.all(res.fu[:2, 0] == 0.0)
    assert np.array_equal(res.normal[2, 0], [1, 0, 0]) and np.array_equal(np.abs(res.fu[2, 0]), [0, 1, 0])
    # far from the origin too (float32 noise in x - Q* is ~1e-5 m there)
    far = mesh_of(trimesh.creation.box(extents=(10.0, 10.0, 4.0)).apply_translation((3000.0, -2000.0, 40.0)))
    res = mesh_closest_points([[3001.3, -2002.7, 45.0]], [far], device=device)
    assert np.array_equal(res.normal[0, 0], [0, 0, 1]) and np.all(res.fu[0, 0] == 0.0)


def test_sign_method_follows_the_mesh(device, rng):
    c, r = np.zeros(3), 3.0
    sphere = icosphere(c, r)
    inside = rng.normal(size=(300, 3))
    inside = inside / np.linalg.norm(inside, axis=1)[:, None] * rng.uniform(0.0, 0.8 * r, size=(300, 1))
    outside = rng.uniform(-3 * r, 3 * r, size=(2000, 3))
    outside = outside[np.linalg.norm(outside, axis=1) > 1.2 * r][:300]
    pts = np.concatenate([inside, outside])
    want = np.r_[np.ones(len(inside), bool), np.zeros(len(outside), bool)]
    # closed and consistent: winding number
    closed = mesh_of(sphere)
    # inside out: oriented outward on loading
    flipped = mesh_of(trimesh.Trimesh(sphere.vertices, sphere.faces[:, ::-1]))
    # closed but inconsistently oriented: parity (needs no orientation)
    faces = sphere.faces.copy()
    faces[::3] = faces[::3, ::-1]
    mixed = mesh_of(trimesh.Trimesh(sphere.vertices, faces, process=False))
    # open (a small hole at the top): winding number, still right away from the hole
    top = sphere.triangles_center[:, 2] > 0.97 * r
    holed = mesh_of(trimesh.Trimesh(sphere.vertices, sphere.faces[~top]))
    assert (closed.watertight, closed.sign_method) == (True, "winding_number")
    assert (flipped.watertight, flipped.sign_method) == (True, "winding_number")
    assert (mixed.watertight, mixed.winding_consistent, mixed.sign_method) == (True, False, "parity")
    assert (holed.watertight, holed.sign_method) == (False, "winding_number")
    res = mesh_closest_points(pts, [closed, flipped, mixed, holed], device=device)
    for j in range(4):
        assert np.array_equal(res.inside[:, j], want), j
    assert np.allclose(res.normal[len(inside):, 1], res.normal[len(inside):, 0], atol=1e-5)
    # a mesh open and mixed up: still loaded, with a warning
    with pytest.warns(UserWarning, match="unreliable"):
        mesh_of(trimesh.Trimesh(sphere.vertices, faces[~top], process=False))
    # overlapping closed parts: the winding number counts a point inside both as inside
    two = trimesh.util.concatenate([sphere, icosphere((2.0, 0.0, 0.0), r)])
    res = mesh_closest_points([[1.0, 0.0, 0.0]], [mesh_of(two)], device=device)
    assert res.inside[0, 0]


# --- the field and the tracer -----------------------------------------------------------


def sphere_pair_scenes(formulation):
    """Two spheres as superquadrics, and the same with the second one a mesh."""
    c1, c2, r1, r2 = (12.0, 3.0, 1.0), (22.0, -4.0, 2.0), 4.0, 3.0
    pl = Planner(formulation=formulation, lambda0=0.2)
    bounds = ((-10, -20, -10), (45, 20, 20))
    common = dict(start=(0.0, 0.0, 1.0), goal=(35.0, 0.0, 2.0), bounds=bounds, uav=UAV(1.0, 0.5), planner=pl)
    both = Scene(obstacles=(Obstacle.sphere(c1, r1), Obstacle.sphere(c2, r2)), **common)
    mixed = Scene(obstacles=(Obstacle.sphere(c1, r1),), meshes=(mesh_of(icosphere(c2, r2, 5), length_scale=r2),), **common)
    return both, mixed, (c1, c2, r1, r2)


@pytest.mark.parametrize("formulation", ["afm", "ifds"])
def test_mesh_sphere_field_matches_the_superquadric_sphere(device, rng, formulation):
    both, mixed, (c1, c2, r1, r2) = sphere_pair_scenes(formulation)
    pts = rng.uniform((-5, -15, -6), (40, 15, 12), size=(6000, 3))
    d1 = np.linalg.norm(pts - c1, axis=1)
    d2 = np.linalg.norm(pts - c2, axis=1)
    # outside both safety shells, and not straight above or below a sphere's centre, where
    # the horizontal tangent turns fast and a facet tilts it
    ok = (d1 > r1 + 0.5 + 0.3) & (d2 > r2 + 0.5 + 0.3)
    for c, d in ((c1, d1), (c2, d2)):
        ok &= np.linalg.norm((pts - c)[:, :2], axis=1) > 0.2 * d
    pts = pts[ok][:2000]
    v_sq = afm.Field(both, device=device).evaluate(pts)
    v_mesh = afm.Field(mixed, device=device).evaluate(pts)
    assert v_mesh.all_converged and np.isfinite(v_mesh.velocity).all()
    err = np.linalg.norm(v_mesh.velocity - v_sq.velocity, axis=1)
    # facets tilt the normal by up to ~0.01 rad; near the shells (λ0 = 0.2) that moves v_d most
    assert np.median(err) < 1e-3 and np.quantile(err, 0.99) < 1e-2 and err.max() < 0.1


def test_mixed_scene_path_matches_the_superquadric_one(device):
    both, mixed, _ = sphere_pair_scenes("afm")
    p = afm.plan(both, device=device)
    q = afm.plan(mixed, device=device)
    assert p.status == q.status == Status.reached
    assert q.length == pytest.approx(p.length, rel=2e-3)
    n = min(len(p.points), len(q.points))
    assert np.abs(p.points[:n] - q.points[:n]).max() < 0.1


def test_no_meshes_is_the_superquadric_field(device, table1):
    pts = np.random.default_rng(1).uniform((-5, -5, 0), (45, 45, 10), size=(500, 3))
    v0 = afm.velocity(table1, pts, device=device)
    v1 = afm.velocity(table1.replace(meshes=()), pts, device=device)
    assert np.array_equal(v0, v1)


def segment_samples(points, per=8):
    t = np.linspace(0.0, 1.0, per, endpoint=False)[:, None, None]
    return (points[:-1] + (points[1:] - points[:-1]) * t).reshape(-1, 3)


@pytest.mark.parametrize("formulation", ["afm", "ifds"])
def test_city_paths_never_enter_a_building(device, city, formulation):
    seeds = np.array([city.start, (-20.0, 60.0, 12.0), (60.0, -25.0, 20.0), (-30.0, -30.0, 8.0), (-25.0, 150.0, 25.0)])
    tr = afm.trace(city, seeds, device=device, formulation=formulation)
    plan = tr.path(0)
    assert plan.status == Status.reached
    tm = city.meshes[0].to_trimesh()
    d0 = city.uav.safety_radius
    for i in range(len(tr)):
        pts = tr.path(i).points
        # every accepted point keeps its safety radius from the buildings, by trimesh
        s = -trimesh.proximity.signed_distance(tm, pts)
        assert s.min() > d0 - 1e-3, (i, s.min())
        # and no step between two of them passes through a building
        seg = segment_samples(pts)
        assert not tm.contains(seg).any()
        assert (-trimesh.proximity.signed_distance(tm, seg)).min() > 0.0
        # the reported least clearance is the least over the sampled points (the goal excepted),
        # the meshes' and the superquadrics'
        n = len(pts) - (1 if tr.path(i).status == Status.reached else 0)
        want = (-trimesh.proximity.signed_distance(tm, pts[:n])).min()
        for row in city.obstacle_rows:
            want = min(want, float(ref.closest_points(pts[:n], row)["signed"].min()))
        assert abs(float(tr.min_clearance[i]) - (want - d0)) < 2e-3, (i, tr.min_clearance[i], want - d0)


def test_city_and_terrain_are_planned_end_to_end(city, terrain):
    for sc, width in ((city, 200.0), (terrain, 280.0)):
        assert len(sc.meshes) == 1 and sc.meshes[0].watertight
        p = afm.plan(sc)
        assert p.status == Status.reached, (sc.name, p.message)
        assert np.allclose(p.points[-1], sc.goal)
        assert np.linalg.norm(np.subtract(sc.goal, sc.start)[:2]) > width  # the far side
        s = -trimesh.proximity.signed_distance(sc.meshes[0].to_trimesh(), p.points)
        assert s.min() > sc.uav.safety_radius - 1e-3
    # the terrain path climbs: the ground under its end is higher than under its start
    z = meshgen.terrain_height(p.points[:, 0], p.points[:, 1])
    assert z.max() > 30.0 and p.highest[2] > z.max()
    # the city has a superquadric too: mixed scenes plan
    assert len(city.obstacles) == 1


def test_collision_with_a_mesh_names_the_mesh(device):
    wall = mesh_of(trimesh.creation.box(extents=(2.0, 40.0, 40.0)))
    sc = Scene((-10.0, 0.0, 0.0), (10.0, 0.0, 0.0), (Obstacle.sphere((0.0, 30.0, 0.0), 2.0),), ((-20, -40, -40), (20, 40, 40)),
               UAV(1.0, 0.5), Planner(max_steps=200), meshes=(wall,))
    # a seed inside the wall's safety shell stops at once, naming obstacle 2 (the mesh, after
    # the one superquadric); the flow head-on at the flat wall stops at its shell
    tr = afm.trace(sc, [sc.start, (-1.2, 0.0, 0.0)], device=device, lambda0=0.0)
    assert tr.status[1] == Status.collided and tr.info[1] == 1 and "obstacle 2" in tr.message(1)
    assert tr.status[0] in (Status.collided, Status.stalled, Status.max_steps)
    pts = tr.path(0).points
    assert -3.0 < pts[:, 0].max() < -1.5  # it creeps up to the shell (x = -1.5) and stops
    assert (mesh_closest_points(pts, [wall], device=device).signed[:, 0] > 0.5).all()


# --- scale ---------------------------------------------------------------------------------


def test_a_million_triangles_load_and_are_queried(tmp_path):
    """Kept fast (about 10 s on 2 cores): generate, write, load, build, query 10,000 points."""
    t0 = time.perf_counter()
    lo, hi = np.array([0.0, 0.0, -5.0]), np.array([200.0, 100.0, 10.0])
    box = meshgen.tessellated_box(lo, hi, cells=708)
    assert len(box.faces) >= 1_000_000
    path = tmp_path / "big.ply"
    box.export(path)
    m = load_mesh(path)
    assert m.triangle_count == len(box.faces) and m.watertight
    rng = np.random.default_rng(0)
    pts = rng.uniform(lo - 5.0, hi + 5.0, size=(10_000, 3))
    res = mesh_closest_points(pts, [m])
    # analytic distance to the box
    q = np.clip(pts, lo, hi)
    out = np.linalg.norm(pts - q, axis=1)
    inside = (pts > lo).all(axis=1) & (pts < hi).all(axis=1)
    depth = np.min(np.minimum(pts - lo, hi - pts), axis=1)
    exact = np.where(inside, -depth, out)
    assert np.abs(res.signed[:, 0] - exact).max() < 1e-3
    # the field too: one mesh obstacle of a million triangles
    sc = Scene((-4.0, 50.0, 2.0), (204.0, 50.0, 2.0), (), ((-10, -10, -10), (210, 110, 30)), UAV(1.0, 0.5), Planner(), meshes=(m,))
    v = afm.Field(sc).evaluate(pts[~inside & (out > 1.0)][:2000])
    assert np.isfinite(v.velocity).all()
    elapsed = time.perf_counter() - t0
    print(f"1M triangles: {elapsed:.1f} s")
    assert elapsed < 60.0


# --- loading and bad input --------------------------------------------------------------


BASE = {"scene": {"start": [-10.0, 0.0, 0.0], "goal": [10.0, 0.0, 6.0]}}


def test_every_format_loads_the_same_mesh(tmp_path):
    box = trimesh.creation.box(extents=(2.0, 3.0, 4.0))
    ref = mesh_of(box)
    for ext in ("obj", "stl", "ply", "glb"):
        path = tmp_path / f"box.{ext}"
        box.export(path)
        m = load_mesh(path)
        assert m.triangle_count == 12 and m.watertight and m.sign_method == "winding_number"
        assert np.allclose(np.sort(m.vertices, axis=0), np.sort(ref.vertices, axis=0), atol=1e-6)


def test_scene_file_meshes_relative_scaled_offset(tmp_path):
    (tmp_path / "meshes").mkdir()
    a = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    b = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    b.apply_translation((3.0, 0.0, 0.0))
    trimesh.Scene([a, b]).export(tmp_path / "meshes" / "two.glb")  # a GLB scene: concatenated
    a.export(tmp_path / "meshes" / "up.obj")
    (tmp_path / "s.toml").write_text(
        '[scene]\nstart = [-10.0, 0.0, 0.0]\ngoal = [10.0, 0.0, 6.0]\n'
        '[[mesh]]\nname = "pair"\nfile = "meshes/two.glb"\nscale = 2.0\noffset = [0.0, 5.0, 1.0]\n'
        '[[mesh]]\nfile = "meshes/up.obj"\nscale = [1.0, 2.0, 3.0]\nup = "y"\nsign = "parity"\nlength_scale = 0.25\n'
        '[[obstacle]]\nshape = "sphere"\ncenter = [0.0, -6.0, 0.0]\nradius = 1.0\n'
    )
    sc = load_scene(tmp_path / "s.toml")
    pair, up = sc.meshes
    assert pair.name == "pair" and pair.triangle_count == 24 and pair.watertight
    lo, hi = pair.bounds
    assert np.allclose(lo, [-1.0, 4.0, 0.0]) and np.allclose(hi, [7.0, 6.0, 2.0])
    # y up: the file's (x, y, z) extents (1, 2, 3) become afm's (x, z, y)
    lo, hi = up.bounds
    assert np.allclose(hi - lo, [1.0, 3.0, 2.0])
    assert up.sign_method == "parity" and up.length_scale == 0.25
    assert np.all(np.asarray(sc.bounds[0]) <= [-1.0, -6.0, -1.0])


def write_scene(tmp_path, mesh_table, name="s.toml"):
    lines = ['[scene]', 'start = [-10.0, 0.0, 0.0]', 'goal = [10.0, 0.0, 6.0]', '[[mesh]]']
    lines += [f"{k} = {v!r}".replace("'", '"') if isinstance(v, str) else f"{k} = {v}" for k, v in mesh_table.items()]
    p = tmp_path / name
    p.write_text("\n".join(lines) + "\n")
    return p


def bad_file(tmp_path, kind):
    if kind == "missing":
        return "nowhere.stl"
    if kind == "empty":
        (tmp_path / "empty.stl").write_bytes(b"")
        return "empty.stl"
    if kind == "text_as_obj":
        (tmp_path / "notes.obj").write_text("these are not the vertices you are looking for\n")
        return "notes.obj"
    if kind == "garbage_glb":
        (tmp_path / "junk.glb").write_bytes(os.urandom(256))
        return "junk.glb"
    if kind == "point_cloud":
        trimesh.PointCloud(np.random.default_rng(0).random((20, 3))).export(tmp_path / "cloud.ply")
        return "cloud.ply"
    if kind == "nan_vertex":
        box = trimesh.creation.box()
        v = box.vertices.copy()
        v[3, 1] = np.nan
        trimesh.Trimesh(v, box.faces, process=False).export(tmp_path / "nan.obj")
        return "nan.obj"
    if kind == "no_triangles_obj":
        (tmp_path / "points.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\n")
        return "points.obj"
    if kind == "degenerate":
        trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [2, 0, 0]], [[0, 1, 2]], process=False).export(tmp_path / "flat.stl")
        return "flat.stl"
    if kind == "wrong_extension":
        (tmp_path / "box.xyz").write_text("1 2 3\n")
        return "box.xyz"
    raise AssertionError(kind)


@pytest.mark.parametrize(
    "kind", ["missing", "empty", "text_as_obj", "garbage_glb", "point_cloud", "nan_vertex", "no_triangles_obj", "degenerate", "wrong_extension"]
)
def test_bad_mesh_files_raise_one_scene_error_naming_the_file(tmp_path, kind):
    name = bad_file(tmp_path, kind)
    path = write_scene(tmp_path, {"file": name})
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # one clear error, not a warning and then an error
        with pytest.raises(SceneError, match=re.escape(name)) as info:
            load_scene(path)
    assert info.value.field in ("file", "faces", "vertices")
    assert "mesh 1" in str(info.value)
    if kind == "nan_vertex":
        assert "finite" in str(info.value)


@pytest.mark.parametrize(
    "table, field",
    [
        ({"file": "m.stl", "colour": "red"}, "colour"),
        ({"name": "no file"}, "file"),
        ({"file": "m.stl", "scale": -1.0}, "scale"),
        ({"file": "m.stl", "scale": [1.0, 2.0]}, "scale"),
        ({"file": "m.stl", "offset": [0.0, 1.0]}, "offset"),
        ({"file": "m.stl", "up": "x"}, "up"),
        ({"file": "m.stl", "sign": "normal"}, "sign"),
        ({"file": "m.stl", "length_scale": 0.0}, "length_scale"),
    ],
)
def test_bad_mesh_keys(tmp_path, table, field):
    trimesh.creation.box().export(tmp_path / "m.stl")
    with pytest.raises(SceneError) as info:
        load_scene(write_scene(tmp_path, table))
    assert info.value.field == field


def test_start_inside_a_mesh_is_refused(tmp_path):
    trimesh.creation.box(extents=(4.0, 4.0, 4.0)).export(tmp_path / "m.stl")
    data = {"scene": {"start": [0.5, 0.0, 0.0], "goal": [10.0, 0.0, 6.0]}, "mesh": [{"file": "m.stl"}]}
    with pytest.raises(SceneError, match="inside obstacle 1"):
        scene_from_dict(data, "s.toml", base_dir=str(tmp_path))
    data["scene"]["start"] = [2.2, 0.0, 0.0]  # outside, but within the safety radius 0.5 m
    with pytest.raises(SceneError, match="safety radius"):
        scene_from_dict(data, "s.toml", base_dir=str(tmp_path))
    data["scene"]["start"] = [-10.0, 0.0, 0.0]
    assert len(scene_from_dict(data, "s.toml", base_dir=str(tmp_path)).meshes) == 1


def test_mesh_obstacles_pickle_without_device_meshes():
    import pickle

    m = mesh_of(trimesh.creation.box())
    m.device_mesh("cpu")
    m2 = pickle.loads(pickle.dumps(m))
    assert m2._device_meshes == {} and np.array_equal(m2.faces, m.faces) and m2.sign_method == m.sign_method
