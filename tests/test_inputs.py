"""Bad input to the public functions: one clear error naming what was wrong and what was expected."""

import dataclasses

import numpy as np
import pytest

import afm
from afm import thrust as th
from afm.scene import Obstacle, SceneError


def raises(kind, needle, call):
    with pytest.raises(kind) as err:
        call()
    assert needle in str(err.value), str(err.value)


def test_scene_and_planner_arguments(table1):
    s = table1
    raises(TypeError, "afm.Scene", lambda: afm.plan(None))
    raises(TypeError, "afm.load_scene", lambda: afm.plan("scenes/table1.toml"))
    raises(TypeError, "afm.Scene", lambda: afm.velocity(None, [[1.0, 2.0, 3.0]]))
    raises(TypeError, "afm.Planner", lambda: afm.plan(s, planner="afm"))
    raises(SceneError, "UAV fields", lambda: afm.plan(s, speed=2.0))
    raises(SceneError, "one of formulation", lambda: afm.trace(s, [[0.0, 0.0, 0.5]], foo=1))
    raises(SceneError, "planner field", lambda: s.replace(planner={"speed": 2.0}))
    raises(SceneError, "Scene field", lambda: s.replace(foo=1))
    raises(SceneError, "afm.Planner", lambda: s.replace(planner=5))
    raises(SceneError, "afm.UAV", lambda: s.replace(uav=None))
    raises(SceneError, "bounds", lambda: afm.Scene((0, 0, 0), (1, 1, 1), bounds=((0, 0, 0), (2, 2, 2), (3, 3, 3))))
    raises(SceneError, "scene data", lambda: afm.scene_from_dict([1, 2]))
    raises(SceneError, "path", lambda: afm.load_scene(None))
    raises(SceneError, "center", lambda: Obstacle.sphere(["1", "2", "3"], 1.0))
    raises(SceneError, "name", lambda: Obstacle.sphere((1, 2, 3), 1.0, name=5))
    raises(SceneError, "parameters of a sphere", lambda: Obstacle("sphere", (0, 0, 0), (1, 2, 3)))
    raises(SceneError, "parameters of a cone", lambda: Obstacle("cone", (0, 0, 0), (1, 1, 1), (1, 1, 5)))
    raises(SceneError, "parameters of a cylinder", lambda: Obstacle("cylinder", (0, 0, 0), (1, 1, 1), (1, 1, 0.2), 3.0))
    # a start given to plan is checked as the scene's own: inside obstacle 1 (Table 1's first sphere)
    raises(SceneError, "inside obstacle 1", lambda: afm.plan(s, start=s.obstacles[0].center))
    raises(SceneError, "bounds", lambda: afm.plan(s, start=(-1e3, 0.0, 1.0)))


def test_steps_the_tracer_cannot_hold(table1):
    # a stall window of more steps than an int32 holds (was a division by zero in the kernel)
    raises(ValueError, "m per step", lambda: afm.plan(table1, step=2.0**-40))
    raises(ValueError, "m per step", lambda: afm.plan(table1.replace(uav={"speed": 1e-12})))
    raises(SceneError, "1e-18", lambda: table1.replace(uav={"speed": 1e-30}))  # beyond float32
    raises(SceneError, "max_steps", lambda: afm.plan(table1, max_steps=3_000_000_000))
    # the paths' buffers would not fit the device: 10⁴ paths of 2³¹ points need 344 TB
    seeds = np.tile(table1.start, (10_000, 1))
    raises(ValueError, "GB", lambda: afm.trace(table1, seeds, max_steps=afm.scene.MAX_STEPS))


def test_result_indices(table1):
    r = afm.trace(table1, [table1.start], max_steps=5)
    for bad in (1, -2, 1.0, "a"):
        raises(IndexError, "path index must be an integer in [-1, 0] (1 paths)", lambda: r.path(bad))
        raises(IndexError, "path index", lambda: r.message(bad))
    assert r.path(-1).points.shape == r.path(0).points.shape
    assert "safety shell" not in r.message(0)
    # a point the least-clearance passes find inside a shell is said, whatever the status
    inside = dataclasses.replace(r, min_clearance=np.array([-0.0125], np.float32))
    assert inside.message(0).endswith("; a point lies 0.0125 m inside an obstacle's safety shell (least clearance -0.0125 m)")
    assert inside.path(0).message == inside.message(0)
    prm = th.ThrustParams(mass_kg=1.0, thrust_max_N=2.0, levels=4, interval_s=0.5, threshold_Ns=0.1, mass_flow_gps=1.0)
    fit = th.fit_thrust(th.thrust_demand(np.zeros((1, 5, 3)), None, 0.1, prm))
    raises(ValueError, "axis must be an integer in [0, 2]", lambda: fit.arcs(0, 3))
    raises(ValueError, "path must be an integer in [0, 0]", lambda: fit.arcs(5, 0))


def test_point_arrays(table1):
    raises(ValueError, "'seeds'", lambda: afm.trace(table1, [[0, 0, 0], [1, 1]]))
    raises(TypeError, "real numbers", lambda: afm.trace(table1, [["0", "0", "0.5"]]))
    raises(TypeError, "real numbers", lambda: afm.trace(table1, np.zeros((1, 3), complex)))
    assert afm.trace(table1, []).count.shape == (0,)
    # beyond 1e18 m the float32 kernels' squared distances overflow (v_d was NaN at 1e20 m)
    raises(ValueError, "within", lambda: afm.velocity(table1, [[1e20, 0.0, 0.0]]))
    assert np.isfinite(afm.velocity(table1, [[1e18, 0.0, 0.0]])).all()


def test_closest_points_arguments(table1):
    p = np.array([[1.0, 2.0, 3.0]])
    assert afm.closest_points(p, table1.obstacles[0]).dist.shape == (1, 1)
    assert afm.closest_points(p, table1, starts=True).dist.shape == (1, 7)
    raises(TypeError, "Obstacle", lambda: afm.closest_points(p, [[0, 0, 0, 1, 1, 1, 1, 1, 1, 0]]))
    raises(ValueError, "row 0", lambda: afm.closest_points(p, np.array([[0, 0, 0, -1, 1, 1, 1, 1, 1, 0.0]])))
    raises(ValueError, "row 0", lambda: afm.closest_points(p, np.array([[np.nan, 0, 0, 1, 1, 1, 1, 1, 1, 0.0]])))
    raises(ValueError, "starts", lambda: afm.closest_points(p, table1, starts="many"))
    raises(ValueError, "only with starts", lambda: afm.closest_points(p, table1, box=5))
    raises(ValueError, "box=(lo, hi)", lambda: afm.closest_points(p, table1, starts=8, box=((0, 0, 0), (0, 1, 1))))


def test_families_arguments(table1):
    s = table1
    # a radius whose shell holds the seed: that path ends at once, "collided", the other is traced
    fam = afm.sweep(s, safety_radius=[0.5, 7.0])
    assert [afm.Status(x) for x in fam.status] == [afm.Status.reached, afm.Status.collided]
    # one whose shell holds the goal, or meets the ball about it from which a path jumps to it
    # (the goal is 9.697 m from obstacle 6): one clear error, as for the scene's own radius
    with pytest.raises(SceneError, match=r"goal \(with a variant's safety_radius 20 m\): .*within its safety radius "
                                         r"20.0 m of\) obstacle 6"):
        afm.sweep(s, safety_radius=[0.5, 20.0])
    with pytest.raises(SceneError, match=r"goal_tolerance \(with a variant's safety_radius 9.5 m\): got 0.5; expected "
                                         r"less than 0.1966 m: .*obstacle 6 \(cone\), its safety shell 9.5 m"):
        afm.sweep(s, safety_radius=[9.5])
    raises(SceneError, "goal_tolerance", lambda: afm.sweep(s, safety_radius=[9.0], goal_tolerance=0.8))
    assert afm.sweep(s, safety_radius=[9.0], goal_tolerance=0.6).status.shape == (1,)
    raises(SceneError, "safety_radius", lambda: afm.sweep(s, safety_radius=[float("nan")]))
    raises(SceneError, "safety_radius", lambda: afm.sweep(s, safety_radius=["0.5"]))
    raises(SceneError, "max_steps", lambda: afm.sweep(s, max_steps=0))
    raises(SceneError, "max_steps", lambda: afm.sweep(s, max_steps=2.5))
    raises(SceneError, "goal_tolerance", lambda: afm.sweep(s, goal_tolerance=-1.0))
    assert afm.sweep(s, np.zeros((0, 3)), lambda0=[0.1, 0.2]).count.shape == (0,)
    raises(ValueError, "plane", lambda: afm.streamline_field(s, plane="xy", shape=(2, 2)))
    raises(ValueError, "offset", lambda: afm.streamline_field(s, offset=1e3, shape=(2, 2)))
    o, u, v = (0, 0, 0), (1, 0, 0), (0, 1, 0)
    raises(ValueError, "'shape'", lambda: afm.grid_seeds(o, u, v, (2,)))
    raises(ValueError, "'shape'", lambda: afm.grid_seeds(o, u, v, (2.7, 2)))
    raises(ValueError, "'origin'", lambda: afm.grid_seeds((0, 0), u, v, (2, 2)))
    rng = np.random.default_rng(0)
    raises(TypeError, "random generator", lambda: afm.box_seeds(None, o, (1, 1, 1), 3))
    raises(ValueError, "lo <= hi", lambda: afm.box_seeds(rng, (1, 0, 0), (0, 1, 1), 3))
    raises(ValueError, "count", lambda: afm.box_seeds(rng, o, (1, 1, 1), 2.5))
    assert afm.box_seeds(rng, o, (1, 1, 1), 3).shape == (3, 3)


def test_thrust_arguments():
    t = np.linspace(0.0, 10.0, 11)
    pos = np.c_[t, np.sin(t), 1.0 + 0 * t][None]
    prm = th.ThrustParams(mass_kg=10.0, thrust_max_N=100.0, levels=100, interval_s=0.25, threshold_Ns=0.5,
                          mass_flow_gps=1.0)
    fine = dataclasses.replace(prm, interval_s=1e-9)
    raises(ValueError, "intervals", lambda: th.thrust_demand(pos, None, 1.0, fine))
    raises(ValueError, "samples", lambda: th.thrust_demand(pos, None, 1.0, prm, timing="cruise", speed=1e-9))
    fit = th.fit_thrust(th.thrust_demand(pos, None, 1.0, prm), device="cpu")
    raises(ValueError, "path", lambda: th.switch_law(fit, 5, 0))
    raises(ValueError, "axis", lambda: th.switch_law(fit, 0, 3))
    raises(ValueError, "path", lambda: th.format_switch_law(fit, -1))
    raises(ValueError, "path", lambda: th.fly(fit).summary(9))
    raises(TypeError, "thresholds", lambda: th.compare_strategies(fit.demand, "abc"))
    raises(ValueError, "rounding", lambda: th.fit_thrust(fit.demand, rounding=["nearest"]))


def test_command_errors(tmp_path, capsys):
    from afm.bench import main as bench
    from afm.studies import main as study

    for argv in (["field", "--n", "0"], ["field", "--k", "abc"], ["field", "--repeat", "0"],
                 ["field", "--nearest", "99"], ["field", "--json", str(tmp_path / "no" / "x.json")]):
        with pytest.raises(SystemExit) as err:
            bench(argv)
        assert err.value.code == 2
        assert "afm bench: error: " in capsys.readouterr().err
    (tmp_path / "afile").write_text("x")
    assert study(["--scenarios", "2", "-o", str(tmp_path / "afile")]) == 2
    assert "afile" in capsys.readouterr().err
    assert study(["--scenarios", "2", "--theta-deg", "400", "-o", str(tmp_path / "s")]) == 2
    assert "--theta-deg" in capsys.readouterr().err


def test_memory_checks_need_no_psutil(table1, monkeypatch):
    # Warp reports 0 B free on the CPU without psutil (not installed by `pip install .`)
    import sys

    from afm.device import free_memory

    monkeypatch.setitem(sys.modules, "psutil", None)  # import psutil fails
    free = free_memory("cpu")
    assert free is None or free > 0
    assert afm.plan(table1, max_steps=3).iterations == 3


def test_interrupted_bench_keeps_its_rows(tmp_path, monkeypatch):
    import json

    from afm import bench

    def interrupt(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(bench, "bench_trace", interrupt)
    out = tmp_path / "bench.json"
    rc = bench.main(["all", "--n", "200", "--numpy-cap", "5", "--repeat", "1", "--formulations", "ifds",
                     "--json", str(out)])
    assert rc == 130
    got = json.loads(out.read_text())
    assert not got["complete"] and {r["problem"] for r in got["rows"]} == {"field"}
