"""Scenes: the shipped tables, and one clear error for each kind of bad scene."""

import math
import os

import numpy as np
import pytest

import afm
from afm import generate, reference
from afm.scene import Obstacle, SceneError, load_scene, scene_from_dict

from conftest import SCENES


def test_tables_are_the_papers(table1, table2):
    assert table1.start == (0.0, 0.0, 0.5) and table1.goal == (40.0, 40.0, 6.0)
    assert table2.start == (0.0, 0.0, 0.5) and table2.goal == (40.0, 40.0, 0.5)
    for sc in (table1, table2):
        assert sc.planner.rho0 == 1.0 and sc.planner.sigma0 == 1.0
        assert len(sc.obstacles) == 7
        assert [o.shape for o in sc.obstacles] == ["sphere"] * 4 + ["cone"] * 2 + ["cylinder"]
    o5 = table1.obstacles[4]
    assert o5.center == (15.0, 10.0, 0.0) and o5.axes == (4.0, 3.0, 6.0) and o5.exponents == (1.0, 1.0, 0.3)
    o7 = table2.obstacles[6]
    assert o7.center == (30.0, 23.0, 0.0) and o7.axes == (5.3, 5.3, 8.5) and o7.exponents == (1.0, 1.0, 10.0)


def test_named_constructors():
    assert Obstacle.sphere((0, 0, 0), 2.0).axes == (2.0, 2.0, 2.0)
    tc = Obstacle.truncated_cone((0, 0, 0), 4.0, 2.0, 6.0)
    assert tc.axes == (4.0, 4.0, 6.0) and math.isclose(tc.taper, -0.5)
    assert Obstacle.cylinder((1, 2, 3), 3.8, 8.0).exponents == (1.0, 1.0, 10.0)
    assert Obstacle.cone((0, 0, 0), (4, 3, 6)).exponents == (1.0, 1.0, 0.3)


BASE = {
    "scene": {"start": [0.0, 0.0, 0.5], "goal": [40.0, 40.0, 6.0]},
    "obstacle": [{"shape": "sphere", "center": [20.0, 20.0, 0.0], "radius": 5.0}],
}


def variant(path, value):
    import copy

    d = copy.deepcopy(BASE)
    node = d
    for key in path[:-1]:
        node = node[key]
    if value is KeyError:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return d


BAD = [
    (("obstacle", 0, "shape"), "pyramid", "shape"),
    (("obstacle", 0, "radius"), 0.0, "radius"),
    (("obstacle", 0, "radius"), -2.0, "radius"),
    (("obstacle", 0, "radius"), float("nan"), "radius"),
    (("obstacle", 0, "radius"), float("inf"), "radius"),
    (("obstacle", 0, "radius"), "five", "radius"),
    (("obstacle", 0, "radius"), KeyError, "radius"),
    (("obstacle", 0, "center"), [1.0, 2.0], "center"),
    (("scene", "start"), KeyError, "start"),
    (("scene", "goal"), [1.0, "x", 2.0], "goal"),
    (("scene", "start"), [20.0, 20.0, 1.0], "start"),  # inside the sphere
    (("scene", "goal"), [20.0, 25.3, 0.0], "goal"),  # within the safety shell
    (("scene", "startt"), [0.0, 0.0, 0.0], "startt"),  # a typo
    (("obstacle", 0, "radiu"), 5.0, "radiu"),
    (("planner",), {"formulation": "potential"}, "formulation"),
    (("planner",), {"lambda0": -0.1}, "lambda0"),
    (("planner",), {"stepp": 1.0}, "stepp"),
    (("uav",), {"safety_radius": 0.0}, "safety_radius"),
    (("scene", "units"), "ft", "units"),
    # beyond the float32 kernels' range: the obstacle would become inf (and vanish) or 0
    (("obstacle", 0, "radius"), 1e39, "radius"),
    (("obstacle", 0, "radius"), 1e-46, "radius"),
    (("obstacle", 0, "center"), [1e39, 0.0, 0.0], "center"),
    (("obstacle", 0, "radius"), 1e9, "axes"),  # beyond the distance solver's range
    (("obstacle",), [{"shape": "superquadric", "center": [20.0, 20.0, 0.0], "axes": [5.0, 5.0, 5.0],
                      "exponents": [1.0, 1.0, 500.0]}], "exponents"),
    (("planner",), {"rho0": 1e39}, "rho0"),
    (("planner",), {"lambda0": 1e39}, "lambda0"),
    # the last step jumps to the goal from within goal_tolerance: that ball must be clear
    (("planner",), {"goal_tolerance": 30.0}, "goal_tolerance"),
]


@pytest.mark.parametrize("path,value,field", BAD, ids=[f"{'.'.join(map(str, p))}={v!r}" for p, v, _ in BAD])
def test_bad_scene_is_refused_clearly(path, value, field):
    with pytest.raises(SceneError) as err:
        scene_from_dict(variant(path, value), source="bad.toml")
    msg = str(err.value)
    assert msg.startswith("bad.toml"), msg
    assert field in msg and "expected" in msg, msg


def test_goal_tolerance_keeps_the_last_step_clear():
    # the goal 10 m beyond a sphere of radius 5 (centre 20, 20, 0), D0 = 0.5 m by default
    base = variant(("scene", "goal"), [20.0, 35.0, 0.0])
    ok = scene_from_dict(variant(("planner",), {"goal_tolerance": 9.4}) | {"scene": base["scene"]}, source="s")
    assert ok.planner.goal_tolerance == 9.4
    with pytest.raises(SceneError, match=r"planner.goal_tolerance: got 9.6; expected less than 9.5 m: the goal lies 10 m "
                                         r"from obstacle 1 \(sphere\)"):
        scene_from_dict(variant(("planner",), {"goal_tolerance": 9.6}) | {"scene": base["scene"]}, source="s")
    # replace() checks it again, and random scenes keep their goal that far from every obstacle
    with pytest.raises(SceneError, match="goal_tolerance"):
        ok.replace(planner={"goal_tolerance": 12.0})
    # so do plan and trace for an override, and the limit named is the nearest obstacle's
    with pytest.raises(SceneError, match="goal_tolerance: got 9.6; expected less than 9.5 m"):
        afm.plan(ok, goal_tolerance=9.6)
    with pytest.raises(SceneError, match="goal_tolerance: got 9.6"):
        afm.trace(ok, [ok.start], planner=afm.Planner(goal_tolerance=9.6))
    two = scene_from_dict(variant(("planner",), {"goal_tolerance": 0.5}) | {"scene": base["scene"], "obstacle": [
        {"shape": "sphere", "center": [20.0, 20.0, 0.0], "radius": 5.0},
        {"shape": "sphere", "center": [20.0, 40.0, 0.0], "radius": 2.0}]}, source="s")  # 3 m from the goal
    with pytest.raises(SceneError, match=r"less than 2.5 m: the goal lies 3 m from obstacle 2"):
        two.replace(planner={"goal_tolerance": 9.0})
    rng = np.random.default_rng(5)
    for _ in range(10):
        sc = generate.random_scene(rng, 20, planner=afm.Planner(goal_tolerance=3.0))
        d = [reference.closest_points(np.asarray(sc.goal)[None], o.row())["dist"][0] for o in sc.obstacles]
        assert min(d) > sc.uav.safety_radius + 3.0


def test_bad_axes_and_exponents():
    for axes in ([1.0, 0.0, 1.0], [1.0, -1.0, 1.0], [1.0, float("nan"), 1.0]):
        with pytest.raises(SceneError, match="axes"):
            Obstacle.ellipsoid((0, 0, 0), axes)
    with pytest.raises(SceneError, match="exponents"):
        Obstacle.superquadric((0, 0, 0), (1, 1, 1), (1, 0, 1))
    with pytest.raises(SceneError, match="f"):
        Obstacle.cone((0, 0, 0), (1, 1, 1), f=1.5)
    with pytest.raises(SceneError, match="f"):
        Obstacle.cylinder((0, 0, 0), 1.0, 1.0, f=0.5)


def test_files(tmp_path):
    with pytest.raises(SceneError, match="missing.toml"):
        load_scene(tmp_path / "missing.toml")
    bad = tmp_path / "broken.toml"
    bad.write_text("[scene\nstart = [0, 0, 0]\n")
    with pytest.raises(SceneError, match="broken.toml.*TOML"):
        load_scene(bad)
    typo = tmp_path / "typo.toml"
    typo.write_text(open(os.path.join(SCENES, "table1.toml")).read().replace("radius = 5.0", "radus = 5.0", 1))
    with pytest.raises(SceneError, match="typo.toml obstacle 1.*radus"):
        load_scene(typo)


def test_every_shipped_scene_loads():
    names = [f for f in os.listdir(SCENES) if f.endswith(".toml")]
    assert {"table1.toml", "table2.toml"} <= set(names)
    for f in names:
        assert isinstance(load_scene(os.path.join(SCENES, f)), afm.Scene)
