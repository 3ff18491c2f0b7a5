"""Tests of the command line (afm.cli), the figures (afm.plot) and the exports (afm.export).

Every subcommand runs once in-process on the shipped scenes at small sizes (module
fixtures); its files must exist, be non-empty and parse back. One real subprocess runs
``python -m afm plan``. The figures are checked on their artists, not their pixels.
"""

import contextlib
import csv
import io
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh

try:
    import afm  # noqa: F401
except ImportError:  # a plain source checkout run as `pytest` from anywhere
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    import afm  # noqa: F401

from afm import cli, export, plot
from afm import thrust as th

ROOT = Path(__file__).resolve().parents[1]
TABLE1 = str(ROOT / "scenes" / "table1.toml")
TABLE2 = str(ROOT / "scenes" / "table2.toml")
STATUS_NAMES = {s.name for s in afm.Status}


def run(argv):
    """main(argv) in-process: (exit status, stdout, stderr)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = cli.main([str(a) for a in argv])
    return rc, out.getvalue(), err.getvalue()


def nonempty(folder, *names):
    for name in names:
        f = Path(folder) / name
        assert f.is_file(), f"{name} was not written"
        assert f.stat().st_size > 0, f"{name} is empty"


def read_csv(path):
    with open(path, newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


# --------------------------------------------------------------------------- subcommands


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Each subcommand once: name -> (rc, stdout, stderr, out folder)."""
    cases = {
        "plan": ["plan", TABLE1, "--compare", "--progress", "on"],
        "field": ["field", TABLE1, "--grid", "12x12", "--slice", "40x40"],
        "sweep": ["sweep", TABLE1, "--lambda0", "0.5,0", "--formulation", "afm,ifds", "--integrator", "euler,rk4"],
        "thrust": ["thrust", TABLE2, "--formulation", "ifds", "--compare"],
        "export": ["export", TABLE2, "--compare", "--resolution", "16"],
    }
    out = {}
    for name, argv in cases.items():
        folder = tmp_path_factory.mktemp(name)
        out[name] = (*run(argv + ["-o", folder, "--device", "cpu"]), folder)
    return out


def test_plan(runs):
    rc, stdout, stderr, folder = runs["plan"]
    assert rc == 0, stderr
    nonempty(folder, "plan_paths.csv", "plan_paths.json", "plan_paths.npz", "plan_scene.png", "plan_scene.svg",
             "plan_heights.png", "plan_heights.svg")
    for head in ("status", "length (m)", "iterations", "clearance (m)", "highest point"):
        assert head in stdout
    assert "afm (improved)" in stdout and "ifds (original)" in stdout
    assert "[" in stderr and "done" in stderr  # the progress bar, forced on
    doc = json.loads((folder / "plan_paths.json").read_text())
    assert [p["label"] for p in doc["paths"]] == ["afm (improved)", "ifds (original)"]
    assert all(p["status"] in STATUS_NAMES for p in doc["paths"])
    rows = read_csv(folder / "plan_paths.csv")
    assert list(rows[0]) == list(export.CSV_COLUMNS)
    npz = np.load(folder / "plan_paths.npz")
    assert npz["points_m"].shape[0] == 2 and npz["points_m"].shape[2] == 3
    for i in range(2):
        mine = [r for r in rows if r["path"] == str(i)]
        assert len(mine) == npz["count"][i] == doc["paths"][i]["points"]
        xyz = np.array([[float(r["x_m"]), float(r["y_m"]), float(r["z_m"])] for r in mine])
        np.testing.assert_allclose(xyz, npz["points_m"][i, : len(mine)], rtol=1e-7, atol=1e-6)
        assert np.all(np.diff([float(r["t_s"]) for r in mine]) > 0)


def test_field(runs):
    rc, stdout, stderr, folder = runs["field"]
    assert rc == 0, stderr
    nonempty(folder, "field_streamlines.npz", "field_slice.npz", "field.json", "field.png", "field.svg")
    z = np.load(folder / "field_streamlines.npz")
    assert z["seeds_m"].shape == (144, 3) and z["status"].shape == (144,)
    assert np.isin(z["status"], [int(s) for s in afm.Status]).all()
    s = np.load(folder / "field_slice.npz")
    assert s["deviation_mps"].shape == (40, 40)
    doc = json.loads((folder / "field.json").read_text())
    assert doc["seeds"] == 144 and sum(doc["status_counts"].values()) == 144
    assert "144 streamlines" in stdout and "reached" in stdout


def test_sweep(runs):
    rc, stdout, stderr, folder = runs["sweep"]
    assert rc == 0, stderr
    nonempty(folder, "sweep_paths.csv", "sweep_paths.json", "sweep_paths.npz", "sweep.png", "sweep.svg")
    doc = json.loads((folder / "sweep_paths.json").read_text())
    assert len(doc["paths"]) == 8  # 2 λ0 × 2 formulations × 2 integrators
    combos = {(p["params"]["lambda0"], p["params"]["formulation"], p["params"]["integrator"]) for p in doc["paths"]}
    assert len(combos) == 8
    assert {r["path"] for r in read_csv(folder / "sweep_paths.csv")} == {str(i) for i in range(8)}
    assert "λ0" in stdout and "rk4" in stdout and "formulation" in stdout


def test_thrust_warns_of_a_path_short_of_the_goal(tmp_path):
    rc, stdout, stderr = run(["thrust", TABLE1, "--max-steps", "8", "--no-figures", "-o", tmp_path])
    assert rc == 0, stderr
    assert "afm: warning: the planned path ended max_steps" in stderr and "short of the goal" in stderr
    assert "warning" not in run(["thrust", TABLE1, "--no-figures", "-o", tmp_path])[2]


def test_path_json_angles_in_degrees(tmp_path):
    """The paths' JSON says angles are in degrees: θ swept in radians is written as theta_deg."""
    res = afm.sweep(afm.load_scene(TABLE1), theta=[0.0, math.pi / 6], formulation=["ifds"])
    f = export.write_paths_json(res.paths(), tmp_path / "p.json", extra={"swept": export.in_degrees({"theta": [0.0, math.pi / 6]})})
    doc = json.loads(open(f).read())
    assert doc["units"]["angle"] == "deg"
    assert [p["params"]["theta_deg"] for p in doc["paths"]] == pytest.approx([0.0, 30.0])
    assert all("theta" not in p["params"] for p in doc["paths"])
    assert doc["swept"]["theta_deg"] == pytest.approx([0.0, 30.0])


def test_thrust(runs):
    rc, stdout, stderr, folder = runs["thrust"]
    assert rc == 0, stderr
    nonempty(folder, "thrust_switch_law.csv", "thrust_switch_law.json", "thrust_switch_law.txt", "thrust_fit.npz",
             "thrust.json", "thrust.png", "thrust.svg")
    assert "S_x = {[0, 0, 0.5]; [40, 40, 0.5]; (" in stdout  # eq. 56: start; end; (time, thrust)
    for ax in "xyz":
        assert f"S_{ax} = {{" in stdout
    rows = read_csv(folder / "thrust_switch_law.csv")
    assert list(rows[0]) == ["path", "axis", "interval", "time_s", "level", "thrust_N"]
    law = json.loads((folder / "thrust_switch_law.json").read_text())
    assert set(law["paths"][0]["switches"]) == {"x", "y", "z"}
    doc = json.loads((folder / "thrust.json").read_text())
    assert doc["fit"]["status"] in {s.name.lower() for s in th.PathStatus}
    assert [r["strategy"] for r in doc["compare"]][:2] == ["none", "every"]
    z = np.load(folder / "thrust_fit.npz")
    assert z["level"].shape[1] == 3 and z["force_N"].shape[1] == 3


def test_export(runs):
    rc, stdout, stderr, folder = runs["export"]
    assert rc == 0, stderr
    nonempty(folder, "scene.glb", "scene.ply", "paths.csv", "paths.json")
    glb = trimesh.load(folder / "scene.glb")
    assert isinstance(glb, trimesh.Scene)
    names = set(glb.geometry)
    assert sum(n.startswith("obstacle_") for n in names) == 7
    assert {"path_0_tube", "path_1_tube", "path_0_line", "path_1_line"} <= names
    ply = trimesh.load(folder / "scene.ply")
    assert isinstance(ply, trimesh.Trimesh) and len(ply.faces) > 1000
    doc = json.loads((folder / "paths.json").read_text())
    assert [p["status"] for p in doc["paths"]] == [r.split()[2] for r in stdout.splitlines()[2:4]]
    assert list(read_csv(folder / "paths.csv")[0]) == list(export.CSV_COLUMNS)


def test_subprocess_plan(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    p = subprocess.run([sys.executable, "-m", "afm", "plan", TABLE1, "--no-figures", "-o", str(tmp_path / "o")],
                       capture_output=True, text=True, env=env, cwd=tmp_path, timeout=120)
    assert p.returncode == 0, p.stderr
    assert "Traceback" not in p.stderr and "Warp" not in p.stdout
    assert p.stdout.splitlines()[2].split()[2] in STATUS_NAMES  # "afm (improved)  reached  61.293 ..."
    nonempty(tmp_path / "o", "plan_paths.csv", "plan_paths.json", "plan_paths.npz")
    bad = subprocess.run([sys.executable, "-m", "afm", "plan", str(tmp_path / "missing.toml")],
                         capture_output=True, text=True, env=env, cwd=tmp_path, timeout=120)
    assert bad.returncode == 2
    assert bad.stderr.strip().count("\n") == 0 and bad.stderr.startswith("afm: error: ")
    assert "missing.toml" in bad.stderr


@pytest.fixture(scope="module")
def bad_scenes(tmp_path_factory):
    d = tmp_path_factory.mktemp("bad")
    (d / "syntax.toml").write_text("[scene\nstart = 1\n")
    (d / "goal.toml").write_text('[scene]\nstart = [0, 0, 0.5]\ngoal = [1, 2]\n')
    (d / "radius.toml").write_text(
        '[scene]\nstart = [0, 0, 0.5]\ngoal = [9, 9, 1]\n[[obstacle]]\nshape = "sphere"\ncenter = [5, 5, 0]\nradius = -2\n'
    )
    (d / "afile").write_text("x")
    (d / "binary.toml").write_bytes(b"\xff\xfe\x00[scene]")
    return d


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["plan", "{d}/nothere.toml"], "nothere.toml"),
        (["plan", "{d}/syntax.toml"], "TOML"),
        (["plan", "{d}/goal.toml"], "scene.goal"),
        (["export", "{d}/radius.toml"], "radius"),
        (["plan", TABLE1, "--lambda0", "-1"], "--lambda0"),
        (["plan", TABLE1, "--step", "fast"], "--step"),
        (["field", TABLE1, "--grid", "12"], "--grid"),
        (["field", TABLE1, "--offset", "1e3"], "--offset"),
        (["sweep", TABLE1, "--formulation", "afm,apf"], "apf"),
        (["thrust", TABLE1, "--levels", "0"], "--levels"),
        (["thrust", TABLE1, "--cruise-speed", "2"], "--cruise-speed"),
        (["plan", TABLE1, "--device", "gpu"], "--device"),
        (["plan", TABLE1, "--device", "cuda:7"], "cuda:7"),
        (["plan", TABLE1, "-o", "{d}/afile"], "afile"),
        (["plan", TABLE1, "--bogus"], "--bogus"),
        (["fly", TABLE1], "fly"),
        (["plan", "{d}/binary.toml"], "UTF-8"),
        (["plan", TABLE1, "--step", "9e-13"], "m per step"),
        (["plan", TABLE1, "--max-steps", "3000000000"], "max_steps"),
        (["plan", TABLE1, "--theta-deg", "400"], "--theta-deg"),
        (["thrust", TABLE1, "--interval", "1e-9"], "interval_s"),
        (["thrust", TABLE1, "--strategy", "every", "--threshold", "0.5"], "--threshold is used only with"),
        (["field", TABLE1, "--grid", "1000000x1000000"], "seed grid needs"),  # not a MemoryError traceback
        (["export", TABLE1, "--resolution", "1000000"], "expected a smaller resolution"),
    ],
)
def test_user_errors(argv, needle, bad_scenes, tmp_path):
    argv = [a.format(d=bad_scenes) for a in argv]
    if "-o" not in argv:
        argv += ["-o", tmp_path]
    rc, stdout, stderr = run(argv)
    assert rc == 2
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, stderr
    assert lines[0].startswith("afm: error: ") and needle in lines[0]
    assert "Traceback" not in stderr


def test_help_documents_units():
    for sub in ("plan", "field", "sweep", "thrust", "export"):
        rc, stdout, _ = run([sub, "--help"])
        assert rc == 0
        for option in ("--device", "--formulation", "--out", "--step", "--safety-radius", "--speed"):
            assert option in stdout
        assert "(m" in stdout and "(s" in stdout and "(m/s" in stdout
    rc, stdout, _ = run(["thrust", "--help"])
    for unit in ("(kg", "(N;", "(N·s", "(g/s", "(m/s²"):
        assert unit in stdout


# --------------------------------------------------------------------------- figures


@pytest.fixture(scope="module")
def table1_paths(request):
    scene = afm.load_scene(TABLE1)
    paths = [export.as_paths(afm.plan(scene, formulation=f))[0] for f in ("afm", "ifds")]
    return scene, paths


def _has_unit(label):
    return "(" in label and label.rstrip().endswith(")")


def test_plot_scene_and_heights(table1_paths, tmp_path):
    scene, paths = table1_paths
    fig = plot.plot_scene(scene, paths, ["afm", "ifds"], file=tmp_path / "scene.png", resolution=16)
    assert len(fig.axes) == 1
    ax = fig.axes[0]
    assert [ax.get_xlabel(), ax.get_ylabel(), ax.get_zlabel()] == ["x (m)", "y (m)", "z (m)"]
    assert len(ax.lines) >= len(paths)
    assert len(ax.collections) >= len(scene.obstacles)  # one surface per obstacle (+ start, goal markers)
    texts = [t.get_text() for t in ax.get_legend().get_texts()]
    assert texts[:2] == ["afm", "ifds"]
    assert fig.afm_files == [str(tmp_path / "scene.png"), str(tmp_path / "scene.svg")]
    nonempty(tmp_path, "scene.png", "scene.svg")

    fig = plot.plot_heights(paths, ["afm", "ifds"])
    (ax,) = fig.axes
    assert _has_unit(ax.get_xlabel()) and "(m)" in ax.get_ylabel()
    assert len(ax.lines) >= len(paths) and ax.get_legend() is not None
    z = ax.lines[0].get_ydata()
    np.testing.assert_allclose(z, paths[0].points[:, 2])
    np.testing.assert_allclose(ax.lines[0].get_xdata()[-1], paths[0].length, rtol=1e-9)


def test_plot_thrust(table1_paths):
    _, paths = table1_paths
    prm = th.ThrustParams(mass_kg=1.5, thrust_max_N=2.0, levels=20, interval_s=0.5, threshold_Ns=0.1, mass_flow_gps=1.0)
    fit = th.fit_thrust(th.thrust_demand(paths[0].points[None], None, 1.0, prm))
    fig = plot.plot_thrust(fit, 0)
    assert len(fig.axes) == 4
    for ax, unit in zip(fig.axes, ["(N)", "(N)", "(N)", "(N·s)"]):
        assert unit in ax.get_ylabel()
    assert fig.axes[-1].get_xlabel() == "t (s)"
    for ax in fig.axes[:3]:
        assert len(ax.lines) >= 3  # F*(t), interval mean, fitted levels (+ the zero line)
    assert fig.axes[0].get_legend() is not None
    fitted = fig.axes[0].lines[2].get_ydata()[:-1]
    np.testing.assert_allclose(fitted, fit.thrust_N[0, : int(fit.demand.interval_count[0]), 0])


def test_plot_field():
    scene = afm.load_scene(TABLE1)
    seeds, res = afm.streamline_field(scene, shape=(6, 6))
    sl = plot.field_slice(scene, shape=(30, 20))
    assert sl.deviation.shape == (20, 30) and np.isnan(sl.deviation[sl.inside]).all()
    assert np.nanmin(sl.deviation) >= 0
    fig = plot.plot_field(scene, seeds, res, slice=sl)
    main_axes = [a for a in fig.axes if a.get_label() != "<colorbar>"]
    assert len(main_axes) == 2 and len(fig.axes) == 4  # two panels, two colour bars
    for ax in main_axes:
        assert ax.get_xlabel() == "x (m)" and ax.get_ylabel() == "y (m)"
    bars = [a for a in fig.axes if a.get_label() == "<colorbar>"]
    assert "(m/s)" in bars[0].get_ylabel() and "(m/s)" in bars[1].get_ylabel()
    from matplotlib.collections import LineCollection

    lcs = [c for c in main_axes[0].collections if isinstance(c, LineCollection) and c.get_array() is not None]
    assert lcs and len(lcs[0].get_segments()) == sum(max(int(n) - 1, 0) for n in res.count)
    assert main_axes[0].get_legend() is not None
    assert not lcs[0].get_rasterized()  # a few streamlines stay vector in the SVG


def test_plot_field_rasterizes_many_streamlines(tmp_path, monkeypatch):
    """Above plot.RASTER_SEGMENTS segments the streamlines are one image in the SVG (one
    element per segment made 10⁴ streamlines a ~50 MB file): the SVG shrinks, its vector
    elements are the rest of the figure."""
    from matplotlib.collections import LineCollection

    scene = afm.load_scene(TABLE1)
    seeds, res = afm.streamline_field(scene, shape=(8, 8))
    sizes = {}
    for name, limit in (("vector", 10**9), ("raster", 0)):
        monkeypatch.setattr(plot, "RASTER_SEGMENTS", limit)
        fig = plot.plot_field(scene, seeds, res, file=tmp_path / name)
        svg = (tmp_path / f"{name}.svg").read_text()
        lc = [c for c in fig.axes[0].collections if isinstance(c, LineCollection) and c.get_array() is not None][0]
        assert lc.get_rasterized() == (name == "raster")
        sizes[name] = (len(svg), svg.count("<path"), svg.count("<image"), len(lc.get_segments()))
        assert fig.afm_files == [str(tmp_path / f"{name}.png"), str(tmp_path / f"{name}.svg")]
    segments = sizes["vector"][3]
    assert segments > 1000
    assert sizes["raster"][2] == sizes["vector"][2] + 1  # (the colour bar is an image in both)
    assert sizes["vector"][1] - sizes["raster"][1] >= segments  # every segment's element is gone
    assert sizes["raster"][0] < sizes["vector"][0]


def test_plot_sweep():
    scene = afm.load_scene(TABLE1)
    res = afm.sweep(scene, lambda0=[0.5, 0.2, 0.0], formulation=["afm", "ifds"])
    fig = plot.plot_sweep(scene, res, resolution=12)
    assert len(fig.axes) == 2
    ax3, ax2 = fig.axes
    assert ax3.get_zlabel() == "z (m)" and "(m)" in ax2.get_xlabel() and "(m)" in ax2.get_ylabel()
    assert len(ax3.lines) >= 6 and len(ax2.lines) >= 6
    assert ax3.get_legend() is not None and ax2.get_legend() is not None
    labels = [t.get_text() for t in ax2.get_legend().get_texts()]
    assert labels[0].startswith("λ0 = 0.5") and any("ifds" in t for t in labels)
    colors = {tuple(ax2.lines[i].get_color()) for i in range(0, 12, 2)}
    assert len(colors) == 3  # one colour per λ0


# --------------------------------------------------------------------------- meshes


def test_obstacle_meshes_true_to_shape():
    sphere = afm.Obstacle.sphere((1.0, 2.0, 0.0), 5.0)
    m = export.obstacle_mesh(sphere, azimuths=64, meridians=64)
    assert m.is_watertight and m.is_winding_consistent and m.volume > 0  # outward normals
    assert abs(m.volume - 4 / 3 * math.pi * 125) / (4 / 3 * math.pi * 125) < 0.01
    half = export.obstacle_mesh(sphere, azimuths=64, meridians=64, z_min=0.0)
    assert half.is_watertight and abs(half.volume - m.volume / 2) < 0.01 * m.volume
    assert half.bounds[0][2] == pytest.approx(0.0)
    cyl = afm.Obstacle.cylinder((0.0, 0.0, 0.0), 3.8, 8.0, f=10.0)
    g, r = export.surface_grid(cyl, azimuths=64, meridians=48)
    radius = np.hypot(g[..., 0], g[..., 1])
    assert radius.max() == pytest.approx(3.8, rel=1e-6)
    assert g[..., 2].min() == pytest.approx(-8.0) and g[..., 2].max() == pytest.approx(8.0)
    # the profile polyline (r, z) follows the true profile r = R (1 - |z/c|^20)^(1/2), rims included
    prof = np.stack([radius[:, 0], g[:, 0, 2]], axis=1)
    sv = np.sin(np.linspace(-0.5 * math.pi, 0.5 * math.pi, 4001))
    zt = 8.0 * np.concatenate([np.linspace(-1, 1, 4001), np.sign(sv) * np.abs(sv) ** 0.1])  # both charts
    true = np.stack([3.8 * np.sqrt(np.clip(1 - np.abs(zt / 8.0) ** 20, 0, 1)), zt], axis=1)
    a, ab = prof[:-1], np.diff(prof, axis=0)
    rel = true[:, None, :] - a[None]
    tt = np.clip((rel * ab[None]).sum(-1) / (ab * ab).sum(-1)[None], 0.0, 1.0)
    gap = np.linalg.norm(rel - tt[..., None] * ab[None], axis=-1).min(axis=1)  # to the nearest segment
    assert gap.max() < 0.05  # m, with 48 meridian samples on a 3.8 m x 16 m cylinder
    mesh = export.obstacle_mesh(cyl)
    exact = math.pi * 3.8**2 * 8.0 * (2 - 2 / 21)  # ∫ π R² (1 - |ζ|^20) c dζ
    polygon = 48 * math.sin(2 * math.pi / 48) / (2 * math.pi)  # area of the 48-gon over the circle's
    assert mesh.is_watertight and mesh.volume == pytest.approx(exact * polygon, rel=5e-3)
    tube = export.path_tube(np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [1, 1, 1.0]]), 0.1)
    assert tube.is_watertight and tube.volume > 0


def test_study_and_bench_subcommands(tmp_path):
    import json as _json

    from afm.cli import main as _main

    out = tmp_path / "study"
    rc = _main(["study", "--scenarios", "2", "--obstacles", "3-4", "--variants", "afm", "--max-steps", "80",
                "--seed", "3", "-o", str(out), "--quiet", "--no-plots"])
    assert rc == 0
    csvs = list(out.rglob("*.csv"))
    assert csvs and all(p.stat().st_size > 0 for p in csvs)
    js = tmp_path / "bench.json"
    rc = _main(["bench", "field", "--n", "400", "--numpy-cap", "10", "--repeat", "1", "--json", str(js)])
    assert rc == 0
    rows = _json.loads(js.read_text())["rows"]
    assert {r["backend"] for r in rows} >= {"numpy", "warp cpu"}
    assert all(r["time_s"] > 0 for r in rows)
    assert _main(["study", "--scenarios", "-1", "-o", str(out)]) == 2
