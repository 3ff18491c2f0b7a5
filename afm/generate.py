"""Random scenes: K obstacles of mixed shapes in a box, start and goal clear of them.

A (seed, index) pair always gives the same scene: the generator is seeded with
``numpy.random.SeedSequence(seed, spawn_key=(index,))``. Lengths in metres.
"""

from __future__ import annotations

import numpy as np

from .scene import UAV, Obstacle, Planner, Scene, SHAPES

__all__ = ["random_obstacle", "random_scene", "scene_rng"]

MIXED = ("sphere", "ellipsoid", "cone", "cylinder", "truncated_cone")


def scene_rng(seed: int, index: int) -> np.random.Generator:
    """The generator of scene ``index`` of a study seeded with ``seed``."""
    if seed < 0 or index < 0:
        raise ValueError(f"seed and index must be non-negative, got seed={seed}, index={index}")
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(index,)))


def random_obstacle(rng: np.random.Generator, center, shape: str, size: tuple[float, float]) -> Obstacle:
    """One obstacle of ``shape`` centred at ``center`` with radii in ``size`` = (lo, hi) m."""
    lo, hi = size
    r = lambda: float(rng.uniform(lo, hi))  # noqa: E731
    if shape == "sphere":
        return Obstacle.sphere(center, r())
    if shape == "ellipsoid":
        return Obstacle.ellipsoid(center, (r(), r(), r()))
    if shape == "cone":
        return Obstacle.cone(center, (r(), r(), 1.5 * r()), f=float(rng.uniform(0.3, 0.6)))
    if shape == "cylinder":
        return Obstacle.cylinder(center, r(), 1.5 * r(), f=float(rng.choice([4.0, 10.0])))
    if shape == "truncated_cone":
        return Obstacle.truncated_cone(center, r(), r(), 1.5 * r(), f=float(rng.choice([4.0, 10.0])))
    raise ValueError(f"unknown shape {shape!r}; valid: {', '.join(s for s in SHAPES if s != 'superquadric')}")


def _clear(p: np.ndarray, obstacles, d0: float) -> bool:
    from . import reference

    for o in obstacles:
        if np.linalg.norm(p - np.asarray(o.center)) > o.bounding_radius + d0:
            continue
        c = reference.closest_points(p[None, :], o.row())
        if c["inside"][0] or c["dist"][0] <= d0 * 1.05:
            return False
    return True


def random_scene(
    rng: np.random.Generator,
    obstacle_count: int,
    *,
    box: tuple[tuple[float, float, float], tuple[float, float, float]] = ((0.0, 0.0, 0.0), (40.0, 40.0, 10.0)),
    size: tuple[float, float] = (1.5, 5.0),
    shapes: tuple[str, ...] = MIXED,
    ground: bool = True,
    min_gap: float | None = None,
    uav: UAV | None = None,
    planner: Planner | None = None,
    max_tries: int = 200,
) -> Scene:
    """A scene of ``obstacle_count`` obstacles of random ``shapes`` in ``box`` (m).

    ground: centres on z = box z-min (obstacles standing on the ground) or anywhere;
    min_gap: if given, centres are placed so that bounding spheres keep this gap (m) (no
    overlap); None allows overlap. Start and goal lie on opposite faces of the box in x,
    outside every obstacle and its safety shell (the goal by planner.goal_tolerance more).
    """
    if obstacle_count < 0:
        raise ValueError(f"obstacle_count must be >= 0, got {obstacle_count}")
    if size[0] <= 0 or size[1] < size[0]:
        raise ValueError(f"size must be (lo, hi) with 0 < lo <= hi, got {size}")
    uav = uav or UAV()
    lo, hi = np.asarray(box[0], float), np.asarray(box[1], float)
    obstacles: list[Obstacle] = []
    tries = 0
    while len(obstacles) < obstacle_count:
        tries += 1
        if tries > max_tries * max(obstacle_count, 1):
            raise ValueError(f"could not place {obstacle_count} obstacles in {box} with min_gap={min_gap}")
        c = rng.uniform(lo, hi)
        c[0] = rng.uniform(lo[0] + 0.15 * (hi[0] - lo[0]), hi[0] - 0.15 * (hi[0] - lo[0]))
        if ground:
            c[2] = lo[2]
        o = random_obstacle(rng, tuple(c), str(rng.choice(shapes)), size)
        if min_gap is not None and any(
            np.linalg.norm(np.asarray(o.center) - np.asarray(p.center)) < o.bounding_radius + p.bounding_radius + min_gap
            for p in obstacles
        ):
            continue
        obstacles.append(o)
    planner = planner or Planner()
    ends = []
    for x, reach in ((lo[0], 0.0), (hi[0], planner.goal_tolerance)):
        for _ in range(max_tries):
            p = np.array([x, rng.uniform(lo[1], hi[1]), rng.uniform(lo[2] + 0.5, max(hi[2] * 0.5, lo[2] + 1.0))])
            if _clear(p, obstacles, uav.safety_radius + reach):  # the goal: its reach ball clear too (Scene)
                ends.append(tuple(p))
                break
        else:
            raise ValueError("could not place a start or goal clear of the obstacles")
    span = hi - lo
    bounds = (tuple(lo - 0.5 * span - 10.0), tuple(hi + 0.5 * span + 10.0))
    return Scene(ends[0], ends[1], tuple(obstacles), bounds, uav, planner, "random", "<random scene>")
