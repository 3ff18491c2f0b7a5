"""Scenes: obstacles, start, goal, bounds, and the UAV's and planner's parameters.

Lengths in metres, speeds in m/s, times in s, angles in radians (``theta_deg`` in files).
Scene files are TOML (read with the standard library); see ``scenes/table1.toml``.
Every check raises :class:`SceneError` naming the file, the field, the value and what
was expected.
"""

from __future__ import annotations

import dataclasses
import math
import os
import tomllib
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = [
    "SceneError",
    "Obstacle",
    "UAV",
    "Planner",
    "Scene",
    "load_scene",
    "scene_from_dict",
    "FORMULATIONS",
    "SHAPES",
]

FORMULATIONS = ("afm", "ifds")
INTEGRATORS = ("euler", "rk4")
SHAPES = ("sphere", "ellipsoid", "cone", "cylinder", "truncated_cone", "superquadric")


class SceneError(ValueError):
    """A scene, or one of its fields, is malformed."""

    def __init__(self, where: str, fieldname: str, value: Any, expected: str):
        self.where, self.field, self.value, self.expected = where, fieldname, value, expected
        super().__init__(f"{where}: {fieldname}: got {value!r}; expected {expected}")


# the kernels run in float32 and square lengths: every scene number stays within these
# (a semi-axis of 1e39 m became inf and its obstacle vanished; one of 1e-46 m became 0)
LARGEST = 1.0e18
SMALLEST = 1.0e-18
_POSITIVE = f"a positive finite number in [{SMALLEST:g}, {LARGEST:g}]"
# the distance solver's tested range (float32; far outside it answers stop converging)
AXES_RANGE = (1.0e-6, 1.0e8)  # m, semi-axes
EXPONENTS_RANGE = (1.0e-2, 1.0e2)  # d, e, f


def _positive(where: str, name: str, value: Any) -> float:
    if not is_real(value):
        raise SceneError(where, name, value, _POSITIVE)
    v = float(value)
    if not SMALLEST <= v <= LARGEST:  # NaN too
        raise SceneError(where, name, value, _POSITIVE)
    return v


def _number(where: str, name: str, value: Any, lo: float = -LARGEST, hi: float = LARGEST, open_lo=False) -> float:
    if not is_real(value):
        raise SceneError(where, name, value, f"a finite number in {'(' if open_lo else '['}{lo}, {hi}]")
    v = float(value)
    if not math.isfinite(v) or v < lo or v > hi or (open_lo and v == lo):
        raise SceneError(where, name, value, f"a finite number in {'(' if open_lo else '['}{lo}, {hi}]")
    return v


def is_real(x: Any) -> bool:
    """A real number (int, float, a NumPy one or a 0-d array of one), not a bool or a string."""
    if isinstance(x, np.ndarray) and x.ndim == 0:
        x = x[()]
    return not isinstance(x, (bool, np.bool_)) and isinstance(x, (int, float, np.integer, np.floating))


def is_integer(x: Any, lo: int = -(2**63), hi: int = 2**63 - 1) -> bool:
    """An int (or NumPy integer) in [lo, hi], not a bool."""
    return not isinstance(x, (bool, np.bool_)) and isinstance(x, (int, np.integer)) and lo <= x <= hi


def is_sequence(x: Any) -> bool:
    """Something to iterate over as a list of items: not a string, bytes or a dict."""
    return hasattr(x, "__iter__") and not isinstance(x, (str, bytes, dict))


def _vec3(where: str, name: str, value: Any) -> tuple[float, float, float]:
    ok = isinstance(value, (list, tuple, np.ndarray)) and len(value) == 3 and all(is_real(x) for x in value)
    if ok:
        v = tuple(float(x) for x in value)
        ok = all(abs(x) <= LARGEST for x in v)  # NaN too
    if not ok:
        raise SceneError(where, name, value, f"a list of 3 finite numbers [x, y, z] (m) within ±{LARGEST:g}")
    return v  # type: ignore[return-value]


def _positive3(where: str, name: str, value: Any) -> tuple[float, float, float]:
    v = _vec3(where, name, value)
    for x in v:
        if x < SMALLEST:
            raise SceneError(where, name, value, f"3 positive finite numbers in [{SMALLEST:g}, {LARGEST:g}]")
    return v


@dataclass(frozen=True)
class Obstacle:
    """A superquadric obstacle (docs/method.md §1).

    center: (m); axes: semi-axes a, b, c (m); exponents: d, e, f; taper: k (a = a0 (1 + k|ζ|)).
    Use the named constructors: :meth:`sphere`, :meth:`ellipsoid`, :meth:`cone`,
    :meth:`cylinder`, :meth:`truncated_cone`, :meth:`superquadric`.
    """

    shape: str
    center: tuple[float, float, float]
    axes: tuple[float, float, float]
    exponents: tuple[float, float, float] = (1.0, 1.0, 1.0)
    taper: float = 0.0
    name: str = ""

    def __post_init__(self):
        if self.name is None:
            object.__setattr__(self, "name", "")
        if not isinstance(self.name, str):
            raise SceneError(f"obstacle {self.shape}", "name", self.name, "a string")
        w = f"obstacle {self.name or self.shape}"
        if self.shape not in SHAPES:
            raise SceneError(w, "shape", self.shape, f"one of {', '.join(SHAPES)}")
        object.__setattr__(self, "center", _vec3(w, "center", self.center))
        object.__setattr__(self, "axes", _positive3(w, "axes", self.axes))
        object.__setattr__(self, "exponents", _positive3(w, "exponents", self.exponents))
        for name, (lo, hi), unit in (("axes", AXES_RANGE, " m"), ("exponents", EXPONENTS_RANGE, "")):
            if not all(lo <= x <= hi for x in getattr(self, name)):
                raise SceneError(w, name, getattr(self, name), f"3 numbers in [{lo:g}, {hi:g}]{unit} (the distance "
                                 "solver's range)")
        object.__setattr__(self, "taper", _number(w, "taper", self.taper, -1.0, math.inf, open_lo=True))
        (a, b, _), (d, e, f), k = self.axes, self.exponents, self.taper
        need = {  # what the named constructor of each shape makes (a superquadric: anything)
            "sphere": (a == b == self.axes[2] and d == e == f == 1.0 and k == 0.0, "equal semi-axes, exponents 1, taper 0"),
            "ellipsoid": (d == e == f == 1.0 and k == 0.0, "exponents (1, 1, 1), taper 0"),
            "cone": (d == e == 1.0 and 0.0 < f < 1.0 and k == 0.0, "exponents (1, 1, f) with 0 < f < 1, taper 0"),
            "cylinder": (a == b and d == e == 1.0 and f > 1.0 and k == 0.0, "a = b, exponents (1, 1, f) with f > 1, taper 0"),
            "truncated_cone": (a == b and d == e == 1.0 and f > 1.0, "a = b, exponents (1, 1, f) with f > 1"),
        }
        if self.shape in need and not need[self.shape][0]:
            raise SceneError(w, "shape", self.shape, f"parameters of a {self.shape}: {need[self.shape][1]} "
                             f"(got axes {self.axes}, exponents {self.exponents}, taper {k}; use Obstacle.{self.shape} "
                             "or Obstacle.superquadric)")

    @classmethod
    def sphere(cls, center, radius: float, name: str = "") -> "Obstacle":
        """Sphere of ``radius`` (m)."""
        r = _positive(f"obstacle {name or 'sphere'}", "radius", radius)
        return cls("sphere", center, (r, r, r), (1.0, 1.0, 1.0), 0.0, name)

    @classmethod
    def ellipsoid(cls, center, axes, name: str = "") -> "Obstacle":
        """Ellipsoid with semi-axes ``axes`` = (a, b, c) (m)."""
        return cls("ellipsoid", center, axes, (1.0, 1.0, 1.0), 0.0, name)

    @classmethod
    def cone(cls, center, axes, f: float = 0.3, name: str = "") -> "Obstacle":
        """Cone of base semi-axes a, b and height c (m) above ``center``; 0 < f < 1."""
        f = _number(f"obstacle {name or 'cone'}", "f", f, 0.0, 1.0, open_lo=True)
        if f >= 1.0:
            raise SceneError(f"obstacle {name or 'cone'}", "f", f, "a number in (0, 1) for a cone")
        return cls("cone", center, axes, (1.0, 1.0, f), 0.0, name)

    @classmethod
    def cylinder(cls, center, radius: float, half_height: float, f: float = 10.0, name: str = "") -> "Obstacle":
        """Cylinder of ``radius`` and half-height (m) about ``center``; f > 1 sharpens its caps."""
        w = f"obstacle {name or 'cylinder'}"
        r = _positive(w, "radius", radius)
        h = _positive(w, "half_height", half_height)
        f = _positive(w, "f", f)
        if f <= 1.0:
            raise SceneError(w, "f", f, "a number > 1 for a cylinder")
        return cls("cylinder", center, (r, r, h), (1.0, 1.0, f), 0.0, name)

    @classmethod
    def truncated_cone(
        cls, center, r1: float, r2: float, half_height: float, f: float = 10.0, name: str = ""
    ) -> "Obstacle":
        """Truncated cone: radius ``r1`` (m) at the centre's height, ``r2`` at ±half_height."""
        w = f"obstacle {name or 'truncated_cone'}"
        r1 = _positive(w, "r1", r1)
        r2 = _positive(w, "r2", r2)
        h = _positive(w, "half_height", half_height)
        f = _positive(w, "f", f)
        if f <= 1.0:
            raise SceneError(w, "f", f, "a number > 1 for a truncated cone")
        return cls("truncated_cone", center, (r1, r1, h), (1.0, 1.0, f), (r2 - r1) / r1, name)

    @classmethod
    def superquadric(cls, center, axes, exponents, taper: float = 0.0, name: str = "") -> "Obstacle":
        """General superquadric of eq. 55 with semi-axes (m), exponents (d, e, f) and taper."""
        return cls("superquadric", center, axes, exponents, taper, name)

    def row(self) -> np.ndarray:
        """The kernel row: [x0, y0, z0, a, b, c, d, e, f, k] (float64)."""
        return np.array([*self.center, *self.axes, *self.exponents, self.taper], dtype=np.float64)

    @property
    def bounding_radius(self) -> float:
        """Radius (m) of a sphere about the centre that holds the obstacle."""
        s = 1.0 + max(self.taper, 0.0)
        a, b, c = self.axes
        return math.sqrt((a * s) ** 2 + (b * s) ** 2 + c**2)


@dataclass(frozen=True)
class UAV:
    """The vehicle: cruise ``speed`` C (m/s) of the target flow; ``safety_radius`` D0 (m)."""

    speed: float = 1.0
    safety_radius: float = 0.5

    def __post_init__(self):
        _positive("uav", "speed", self.speed)
        _positive("uav", "safety_radius", self.safety_radius)


MAX_NEAREST = 16  # largest Planner.nearest: the terms a kernel thread holds (kernels/field.py LOCAL_TERMS)
MAX_STEPS = 2**31 - 3  # largest Planner.max_steps: a path's max_steps + 2 points index an int32 array


@dataclass(frozen=True)
class Planner:
    """Planner parameters.

    formulation: "afm" (the paper's improved method) or "ifds" (the original IFDS);
    step: integration step Δt (s); rho0, sigma0: repulsive and tangential parameters
    (dimensionless, > 0);
    lambda0: saturation threshold of λ (dimensionless, ≥ 0; 0 means λ = sign(s));
    theta: IFDS tangent direction angle (rad); integrator: "euler" or "rk4";
    max_steps: step cap per path; goal_tolerance: reach radius (m): a path within it of the
    goal ends with a straight step to the goal, so Scene asks that ball to clear every safety
    shell (the goal at least D0 + goal_tolerance from every obstacle);
    nearest: 0 (default) lets every obstacle into the field; m in 1..16 lets in, per point,
    only the m superquadrics nearest by a cheap key ("ifds" Γ - 1, "afm" a lower bound of
    D* - D0 from the bounding box and ball), for scenes of many obstacles; the tracer's
    clearance still covers every obstacle (docs/method.md §6 gives the change it makes).
    """

    formulation: str = "afm"
    step: float = 1.0
    rho0: float = 1.0
    sigma0: float = 1.0
    lambda0: float = 0.1
    theta: float = 0.0
    integrator: str = "euler"
    max_steps: int = 500
    goal_tolerance: float = 0.5
    nearest: int = 0

    def __post_init__(self):
        if self.formulation not in FORMULATIONS:
            raise SceneError("planner", "formulation", self.formulation, f"one of {', '.join(FORMULATIONS)}")
        if self.integrator not in INTEGRATORS:
            raise SceneError("planner", "integrator", self.integrator, f"one of {', '.join(INTEGRATORS)}")
        _positive("planner", "step", self.step)
        _positive("planner", "rho0", self.rho0)
        _positive("planner", "sigma0", self.sigma0)
        _number("planner", "lambda0", self.lambda0, 0.0)
        _number("planner", "theta", self.theta, -2 * math.pi, 2 * math.pi)
        _positive("planner", "goal_tolerance", self.goal_tolerance)
        if not is_integer(self.max_steps, 1, MAX_STEPS):
            raise SceneError("planner", "max_steps", self.max_steps, f"an integer in [1, {MAX_STEPS}]")
        if not is_integer(self.nearest, 0, MAX_NEAREST):
            raise SceneError("planner", "nearest", self.nearest, f"an integer in [0, {MAX_NEAREST}]")


@dataclass(frozen=True)
class Scene:
    """A planning problem: start and goal (m), obstacles, bounds (m), UAV and planner."""

    start: tuple[float, float, float]
    goal: tuple[float, float, float]
    obstacles: tuple[Obstacle, ...] = ()
    bounds: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None
    uav: UAV = field(default_factory=UAV)
    planner: Planner = field(default_factory=Planner)
    name: str = ""
    source: str = "<scene>"
    meshes: tuple = ()  # MeshObstacle (afm/mesh.py, docs/meshes.md); obstacle K + j is mesh j

    def __post_init__(self):
        w = self.source
        object.__setattr__(self, "start", _vec3(w, "start", self.start))
        object.__setattr__(self, "goal", _vec3(w, "goal", self.goal))
        for key, kind in (("uav", UAV), ("planner", Planner)):
            if not isinstance(getattr(self, key), kind):
                raise SceneError(w, key, getattr(self, key), f"an afm.{kind.__name__}")
        if not isinstance(self.name, str):
            raise SceneError(w, "name", self.name, "a string")
        for key in ("obstacles", "meshes"):
            if not is_sequence(getattr(self, key)):
                raise SceneError(w, key, getattr(self, key), "a sequence")
        object.__setattr__(self, "obstacles", tuple(self.obstacles))
        for i, o in enumerate(self.obstacles):
            if not isinstance(o, Obstacle):
                raise SceneError(w, f"obstacles[{i}]", o, "an Obstacle")
        object.__setattr__(self, "meshes", tuple(self.meshes))
        if self.meshes:
            from .mesh import MeshObstacle

            for i, m in enumerate(self.meshes):
                if not isinstance(m, MeshObstacle):
                    raise SceneError(w, f"meshes[{i}]", m, "a MeshObstacle")
        if self.bounds is None:
            object.__setattr__(self, "bounds", _default_bounds(self))
        else:
            if not isinstance(self.bounds, (list, tuple, np.ndarray)) or len(self.bounds) != 2:
                raise SceneError(w, "bounds", self.bounds, "a pair (min, max) of [x, y, z] (m)")
            lo = _vec3(w, "bounds.min", self.bounds[0])
            hi = _vec3(w, "bounds.max", self.bounds[1])
            if any(h <= l for l, h in zip(lo, hi)):
                raise SceneError(w, "bounds", self.bounds, "min < max on every axis")
            object.__setattr__(self, "bounds", (lo, hi))
        for name in ("start", "goal"):
            p = np.asarray(getattr(self, name))
            lo, hi = self.bounds
            if np.any(p < lo) or np.any(p > hi):
                raise SceneError(w, name, getattr(self, name), f"a point inside the bounds {lo}..{hi}")
        self._check_clear("start", self.start)
        self._check_clear("goal", self.goal, self.planner.goal_tolerance)

    def _check_clear(self, name: str, point, reach: float = 0.0, d0: float | None = None) -> None:
        """point (and, for the goal, the ball of radius reach about it, from which a path's
        last step jumps to the goal unchecked) outside every obstacle and its safety shell
        (radius d0 m, the UAV's by default)."""
        from . import reference

        p = np.asarray(point, dtype=np.float64)[None, :]
        d0 = self.uav.safety_radius if d0 is None else float(d0)
        found = []  # (signed distance, obstacle number, its name)
        for i, o in enumerate(self.obstacles):
            if np.linalg.norm(p[0] - np.asarray(o.center)) > o.bounding_radius + d0 + reach:
                continue
            c = reference.closest_points(p, o.row())
            found.append((-c["dist"][0] if c["inside"][0] else c["dist"][0], i + 1, o.shape))
        if self.meshes:
            from .mesh import mesh_closest_points

            c = mesh_closest_points(p, self.meshes)
            found += [(float(c.signed[0, j]), len(self.obstacles) + j + 1, f"mesh {m.name or m.source}")
                      for j, m in enumerate(self.meshes)]
        for sd, k, shape in found:
            if sd <= d0:
                what = "inside" if sd < 0 else f"{sd:.3g} m from (within its safety radius {d0} m of)"
                raise SceneError(
                    self.source, name, tuple(point),
                    f"a point outside every obstacle and its safety shell; it is {what} obstacle {k} ({shape})",
                )
        near = min(found, default=None)
        if near is not None and near[0] <= d0 + reach:
            sd, k, shape = near
            raise SceneError(
                self.source, "planner.goal_tolerance", reach,
                f"less than {sd - d0:.4g} m: the goal lies {sd:.4g} m from obstacle {k} ({shape}), its safety "
                f"shell {d0} m, and a path ends with a straight jump to the goal from anywhere within "
                "goal_tolerance of it",
            )

    def check_reach(self, goal_tolerance: float, safety_radius: float | None = None) -> None:
        """SceneError unless the ball of radius goal_tolerance (m) about the goal clears every
        safety shell of radius ``safety_radius`` (m; the UAV's by default): what Scene checks
        for its own planner, plan and trace for overrides, the tracer for each variant."""
        _positive("planner", "goal_tolerance", goal_tolerance)
        if safety_radius is not None:
            _positive("uav", "safety_radius", safety_radius)
        self._check_clear("goal", self.goal, goal_tolerance, safety_radius)

    @property
    def obstacle_rows(self) -> np.ndarray:
        """(K, 10) float64 array of the obstacles' kernel rows."""
        if not self.obstacles:
            return np.zeros((0, 10), dtype=np.float64)
        return np.stack([o.row() for o in self.obstacles])

    def replace(self, **changes) -> "Scene":
        """A copy with fields replaced; ``planner=`` and ``uav=`` accept dicts of changes."""
        known_fields(self.source, "Scene", changes, Scene)
        for key in ("planner", "uav"):
            if isinstance(changes.get(key), dict):
                current = getattr(self, key)
                known_fields(self.source, key, changes[key], type(current))
                changes[key] = dataclasses.replace(current, **changes[key])
        return dataclasses.replace(self, **changes)


def check_scene(scene) -> Scene:
    """``scene`` itself where it is a Scene, else TypeError."""
    if not isinstance(scene, Scene):
        raise TypeError(f"scene must be an afm.Scene (afm.load_scene reads a file), got {type(scene).__name__}")
    return scene


def known_fields(where: str, what: str, changes: dict, cls, hints: dict | None = None) -> None:
    """SceneError for a key of ``changes`` that is no field of the dataclass ``cls``; ``hints``
    adds a word for some of them."""
    names = [f.name for f in dataclasses.fields(cls)]
    for key in changes:
        if key not in names:
            raise SceneError(where, f"{what} field", key, f"one of {', '.join(names)}{(hints or {}).get(key, '')}")


def _default_bounds(scene: Scene):
    pts = [np.asarray(scene.start), np.asarray(scene.goal)]
    for o in scene.obstacles:
        r = o.bounding_radius
        pts += [np.asarray(o.center) - r, np.asarray(o.center) + r]
    for m in scene.meshes:
        pts += list(m.bounds)
    pts = np.array(pts)
    span = max(float(np.ptp(pts, axis=0).max()), 1.0)
    return tuple(pts.min(axis=0) - 0.5 * span), tuple(pts.max(axis=0) + 0.5 * span)


_TOP_KEYS = {"scene", "uav", "planner", "obstacle", "mesh"}
_MESH_KEYS = {"file", "name", "scale", "offset", "up", "sign", "length_scale"}
_SCENE_KEYS = {"name", "units", "start", "goal", "bounds"}
_SHAPE_KEYS = {
    "sphere": {"radius"},
    "ellipsoid": {"axes"},
    "cone": {"axes", "f"},
    "cylinder": {"radius", "half_height", "f"},
    "truncated_cone": {"r1", "r2", "half_height", "f"},
    "superquadric": {"axes", "exponents", "taper"},
}
_REQUIRED = {
    "sphere": {"radius"},
    "ellipsoid": {"axes"},
    "cone": {"axes"},
    "cylinder": {"radius", "half_height"},
    "truncated_cone": {"r1", "r2", "half_height"},
    "superquadric": {"axes", "exponents"},
}


def _unknown(where: str, table: dict, allowed: set) -> None:
    for key in table:
        if key not in allowed:
            raise SceneError(where, key, table[key], f"a known key ({', '.join(sorted(allowed))})")


def _table(where: str, name: str, value: Any) -> dict:
    if not isinstance(value, dict):
        raise SceneError(where, name, value, "a table")
    return value


def scene_from_dict(data: dict, source: str = "<scene>", base_dir: str | None = None) -> Scene:
    """Build and check a :class:`Scene` from the parsed TOML structure ``data``.

    ``[[mesh]]`` files are read relative to ``base_dir`` (default: the current directory).
    """
    if not isinstance(data, dict):
        raise SceneError(source, "scene data", data, f"a table (dict) of {', '.join(sorted(_TOP_KEYS))}")
    _unknown(source, data, _TOP_KEYS)
    sc = _table(source, "scene", data.get("scene", {}))
    _unknown(f"{source} [scene]", sc, _SCENE_KEYS)
    units = sc.get("units", "m")
    if units != "m":
        raise SceneError(source, "scene.units", units, '"m" (metres; D*^ρ depends on the unit)')
    for key in ("start", "goal"):
        if key not in sc:
            raise SceneError(source, f"scene.{key}", None, "a list of 3 finite numbers [x, y, z] (m)")
    bounds = None
    if "bounds" in sc:
        b = _table(source, "scene.bounds", sc["bounds"])
        _unknown(f"{source} [scene.bounds]", b, {"min", "max"})
        if "min" not in b or "max" not in b:
            raise SceneError(source, "scene.bounds", b, "a table with min and max, each [x, y, z] (m)")
        bounds = (_vec3(source, "scene.bounds.min", b["min"]), _vec3(source, "scene.bounds.max", b["max"]))
    start = _vec3(source, "scene.start", sc["start"])
    goal = _vec3(source, "scene.goal", sc["goal"])

    uav_t = _table(source, "uav", data.get("uav", {}))
    _unknown(f"{source} [uav]", uav_t, {f.name for f in dataclasses.fields(UAV)})
    try:
        uav = UAV(**uav_t)
    except SceneError as err:
        raise SceneError(source, f"uav.{err.field}", err.value, err.expected) from None

    pl = dict(_table(source, "planner", data.get("planner", {})))
    allowed = {f.name for f in dataclasses.fields(Planner)} - {"theta"} | {"theta_deg"}
    _unknown(f"{source} [planner]", pl, allowed)
    if "theta_deg" in pl:
        pl["theta"] = math.radians(_number(source, "planner.theta_deg", pl.pop("theta_deg"), -360, 360))
    try:
        planner = Planner(**pl)
    except SceneError as err:
        raise SceneError(source, f"planner.{err.field}", err.value, err.expected) from None

    obs_list = data.get("obstacle", [])
    if not isinstance(obs_list, list):
        raise SceneError(source, "obstacle", obs_list, "an array of tables [[obstacle]]")
    obstacles = []
    for i, ot in enumerate(obs_list):
        w = f"{source} obstacle {i + 1}"
        ot = dict(_table(source, f"obstacle[{i + 1}]", ot))
        shape = ot.pop("shape", None)
        if shape not in SHAPES:
            raise SceneError(w, "shape", shape, f"one of {', '.join(SHAPES)}")
        name = ot.pop("name", "")
        if not isinstance(name, str):
            raise SceneError(w, "name", name, "a string")
        if "center" not in ot:
            raise SceneError(w, "center", None, "a list of 3 finite numbers [x, y, z] (m)")
        center = _vec3(w, "center", ot.pop("center"))
        _unknown(f"{w} ({shape})", ot, _SHAPE_KEYS[shape] | {"name"})
        for key in _REQUIRED[shape]:
            if key not in ot:
                raise SceneError(w, key, None, f"a value for {key} (required for a {shape})")
        try:
            if shape == "sphere":
                o = Obstacle.sphere(center, ot["radius"], name)
            elif shape == "ellipsoid":
                o = Obstacle.ellipsoid(center, ot["axes"], name)
            elif shape == "cone":
                o = Obstacle.cone(center, ot["axes"], ot.get("f", 0.3), name)
            elif shape == "cylinder":
                o = Obstacle.cylinder(center, ot["radius"], ot["half_height"], ot.get("f", 10.0), name)
            elif shape == "truncated_cone":
                o = Obstacle.truncated_cone(center, ot["r1"], ot["r2"], ot["half_height"], ot.get("f", 10.0), name)
            else:
                o = Obstacle.superquadric(center, ot["axes"], ot["exponents"], ot.get("taper", 0.0), name)
        except SceneError as err:
            raise SceneError(w, err.field, err.value, err.expected) from None
        obstacles.append(o)
    meshes = _meshes_from_list(data.get("mesh", []), source, base_dir)
    name = sc.get("name", "")
    if not isinstance(name, str):
        raise SceneError(source, "scene.name", name, "a string")
    return Scene(start, goal, tuple(obstacles), bounds, uav, planner, name, source, meshes)


def _meshes_from_list(mesh_list: Any, source: str, base_dir: str | None) -> tuple:
    """The ``[[mesh]]`` tables: file (relative to the scene file), name, scale, offset, up,
    sign, length_scale (docs/meshes.md §1)."""
    if not isinstance(mesh_list, list):
        raise SceneError(source, "mesh", mesh_list, "an array of tables [[mesh]]")
    if not mesh_list:
        return ()
    from .mesh import load_mesh

    out = []
    for i, mt in enumerate(mesh_list):
        w = f"{source} mesh {i + 1}"
        mt = _table(source, f"mesh[{i + 1}]", mt)
        _unknown(w, mt, _MESH_KEYS)
        file = mt.get("file")
        if not isinstance(file, str) or not file:
            raise SceneError(w, "file", file, "a mesh file path (relative to the scene file)")
        path = file if os.path.isabs(file) else os.path.join(base_dir or os.getcwd(), file)
        name = mt.get("name", "")
        if not isinstance(name, str):
            raise SceneError(w, "name", name, "a string")
        for key in ("up", "sign"):
            if key in mt and not isinstance(mt[key], str):
                raise SceneError(w, key, mt[key], "a string")
        ls = mt.get("length_scale")
        if ls is not None:
            ls = _positive(w, "length_scale", ls)
        offset = _vec3(w, "offset", mt["offset"]) if "offset" in mt else (0.0, 0.0, 0.0)
        out.append(
            load_mesh(
                path, name=name, scale=mt.get("scale", 1.0), offset=offset, up=mt.get("up", "z"),
                sign=mt.get("sign", "auto"), length_scale=ls, where=f"{w} ({file})",
            )
        )
    return tuple(out)


def load_scene(path: str | os.PathLike) -> Scene:
    """Read and check a TOML scene file (see ``scenes/table1.toml``)."""
    if not isinstance(path, (str, bytes, os.PathLike)):
        raise SceneError("<scene>", "path", path, "the path (str or os.PathLike) of a TOML scene file")
    path = os.fsdecode(path)
    if not os.path.isfile(path):
        raise SceneError(path, "file", path, "an existing TOML scene file")
    try:
        with open(path, "rb") as fh:
            data = tomllib.load(fh)
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise SceneError(path, "TOML", str(err), "valid TOML (UTF-8 text)") from None
    return scene_from_dict(data, source=path, base_dir=os.path.dirname(os.path.abspath(path)))
