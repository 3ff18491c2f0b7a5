"""Monte Carlo scenario studies: M random scenes × planner variants, one row per pair.

A study is a checked, frozen :class:`StudySpec`: how scenes are generated
(:class:`SceneSpec`: K obstacles of mixed shapes and sizes in a box, their density and
whether they may overlap), how many there are (M), the planner variants (the Cartesian
product of lists over formulation, λ0, ρ0, σ0, θ, D0, integrator, Δt), the thrust
parameters and the device. Scenario i's scene comes from ``scene_rng(seed, i)`` and the
kernels are deterministic, so the table depends on the spec alone: not on the number of
workers, the chunking of a run into sessions, or the order chunks finish.

>>> spec = StudySpec(scenarios=200, seed=1, variants={"formulation": ["afm", "ifds"]})
>>> result = run_study(spec, "out/study")                 # one process
>>> result = run_study(spec, "out/study", workers=2)     # a local Dask cluster
>>> result.summary["variants"][0]["success_rate"]

Command line: ``python -m afm.studies --scenarios 200 --obstacles 7-20 --variants afm,ifds
-o out/study [--workers N | --scheduler ADDR | --devices LIST]`` (``afm study`` calls
:func:`main`). ``--devices cuda:0,cuda:1`` (or ``all``: every CUDA device Warp sees) runs
one local Dask worker per listed device, each pinned to its device. Dask is optional and
imported only when workers are asked for.

Output folder (docs/studies.md): ``manifest.json`` (the spec; a resume with another spec
is refused), ``chunks/chunk-NNNNN.csv`` (written atomically as each chunk completes; a
rerun skips them), ``results.csv`` (every row, sorted by scenario then variant),
``summary.json`` (success rates with 95 % Wilson intervals, quantiles per variant) and
``success.png``, ``length_ratio.png``.

Units: m, s, degrees where a column says ``_deg``, g (fuel).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import io
import itertools
import json
import math
import os
import re
import sys
import time
import traceback
import uuid
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from .generate import MIXED, random_scene, scene_rng
from .scene import FORMULATIONS, INTEGRATORS, LARGEST, SHAPES, UAV, Planner, Scene, is_integer
from .thrust import ThrustParams

__all__ = [
    "StudyError",
    "SceneSpec",
    "StudySpec",
    "StudyResult",
    "VARIANT_KEYS",
    "COLUMNS",
    "TIMING_COLUMNS",
    "DEFAULT_THRUST",
    "study_scene",
    "run_scenario",
    "run_chunk",
    "run_study",
    "resolve_devices",
    "load_table",
    "deterministic",
    "summarize",
    "wilson_interval",
    "plot_summary",
    "build_parser",
    "main",
]

VARIANT_KEYS = ("formulation", "lambda0", "rho0", "sigma0", "theta", "safety_radius", "integrator", "step")
DEFAULT_THRUST = ThrustParams(
    mass_kg=10.0, thrust_max_N=100.0, levels=100, interval_s=1.0, threshold_Ns=0.5, mass_flow_gps=1.0
)
DEFAULT_OBSTACLES = (7, 20)  # K range when neither obstacles nor density is given
FLOOR_AREA_UNIT_M2 = 1000.0  # density is obstacles per this much box floor (m²)
MAX_OBSTACLES = 10_000  # K per scene at most (the obstacle count, or density's mean count)
Z95 = 1.959963984540054  # two-sided 95 % normal quantile, for the Wilson interval
QUANTILES = (0.05, 0.25, 0.5, 0.75, 0.95)  # reported per metric and variant
PAUSE_ENV = "AFM_STUDY_PAUSE_S"  # testing aid: seconds to sleep after each chunk in one process
MANIFEST_FORMAT = 1  # bump when the chunk files' layout changes

COLUMNS = (
    "scenario",  # scenario index i (scene from scene_rng(seed, i))
    "variant",  # variant index (order of the spec's Cartesian product)
    "variant_name",
    "formulation",
    "lambda0",
    "rho0",
    "sigma0",
    "theta_deg",
    "safety_radius_m",
    "integrator",
    "step_s",
    "obstacles",  # K
    "overlapping_pairs",  # obstacle pairs whose bounding spheres intersect
    "straight_m",  # |goal - start|
    "status",  # afm.Status name, or "no_scene" when the scene could not be generated
    "success",  # 1 reached, 0 otherwise
    "length_m",
    "length_ratio",  # length / straight line
    "min_clearance_m",
    "highest_z_m",
    "max_turn_deg",
    "iterations",
    "flight_time_s",
    "projected_steps",
    "nonconverged",
    "thrust_status",  # afm.thrust.PathStatus name (lower case); empty unless reached
    "fuel_g",
    "fuel_continuous_g",
    "max_deviation_m",
    "rms_deviation_m",
    "switches",
    "wall_s",  # the scenario's wall time: scene, sweep launch(es), thrust fit
)
TIMING_COLUMNS = ("wall_s",)  # the only columns that differ between identical runs
METRICS = (
    "length_m",
    "length_ratio",
    "min_clearance_m",
    "highest_z_m",
    "max_turn_deg",
    "iterations",
    "fuel_g",
    "max_deviation_m",
)


class StudyError(ValueError):
    """A study spec field, a run option or a study folder is not what was expected.

    The message names the field, the value received and what was expected.
    """

    def __init__(self, fieldname: str, value: Any, expected: str, *, what: str = "study spec field"):
        self.field, self.value, self.expected = fieldname, value, expected
        super().__init__(f"{what} {fieldname}: got {value!r}; expected {expected}")


# --------------------------------------------------------------------------- checks


def _int(name: str, value: Any, lo: int, what: str, kind: str = "study spec field") -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < lo:
        raise StudyError(name, value, f"an integer >= {lo} ({what})", what=kind)
    return int(value)


def _float(name: str, value: Any, what: str, *, lo: float = -math.inf, strict: bool = False) -> float:
    ok = not isinstance(value, bool) and isinstance(value, (int, float, np.integer, np.floating))
    v = float(value) if ok else math.nan
    if not ok or not math.isfinite(v) or v < lo or (strict and v == lo):
        bound = "" if lo == -math.inf else f" {'>' if strict else '>='} {lo:g}"
        raise StudyError(name, value, f"a finite number{bound} ({what})")
    return v


def _pair(name: str, value: Any, kind: Callable, what: str) -> tuple:
    if isinstance(value, (str, bytes)) or not hasattr(value, "__len__") or len(value) != 2:
        raise StudyError(name, value, f"a pair (lo, hi) {what}")
    return tuple(kind(f"{name}[{i}]", v) for i, v in enumerate(value))


def _check_value(key: str, value: Any) -> Any:
    name = f"variants[{key!r}]"
    if key == "formulation":
        if value not in FORMULATIONS:
            raise StudyError(name, value, f"one of {', '.join(FORMULATIONS)}")
        return str(value)
    if key == "integrator":
        if value not in INTEGRATORS:
            raise StudyError(name, value, f"one of {', '.join(INTEGRATORS)}")
        return str(value)
    if key == "lambda0":
        return _float(name, value, "saturation threshold λ0, dimensionless", lo=0.0)
    if key == "theta":
        v = _float(name, value, "tangent angle θ in rad, within [-2π, 2π]")
        if abs(v) > 2 * math.pi:
            raise StudyError(name, value, "a finite number in [-2π, 2π] (tangent angle θ, rad)")
        return v
    unit = {"rho0": "dimensionless", "sigma0": "dimensionless", "safety_radius": "D0 in m", "step": "Δt in s"}[key]
    return _float(name, value, unit, lo=0.0, strict=True)


def _check_variants(value: Any) -> tuple:
    if isinstance(value, dict):
        items = list(value.items())
    elif isinstance(value, (list, tuple)) and all(isinstance(p, (list, tuple)) and len(p) == 2 for p in value):
        items = [tuple(p) for p in value]
    else:
        raise StudyError("variants", value, f"a mapping from variant keys ({', '.join(VARIANT_KEYS)}) to lists of values")
    out, seen = [], set()
    for key, vals in items:
        if key not in VARIANT_KEYS:
            raise StudyError("variants", key, f"a variant key: one of {', '.join(VARIANT_KEYS)}")
        if key in seen:
            raise StudyError("variants", key, "each variant key once")
        seen.add(key)
        if isinstance(vals, (str, bytes)) or not isinstance(vals, (list, tuple, np.ndarray)):
            vals = [vals]
        vals = tuple(_check_value(key, v) for v in vals)
        if not vals:
            raise StudyError(f"variants[{key!r}]", list(vals), "at least one value")
        if len(set(vals)) != len(vals):
            raise StudyError(f"variants[{key!r}]", list(vals), "distinct values")
        out.append((key, vals))
    if not out:
        raise StudyError("variants", value, "at least one variant key with at least one value")
    return tuple(out)


DEVICE_RE = re.compile(r"^(cpu|cuda(:\d+)?)$")


def device_kind(name: str) -> str:
    """"cpu" or "cuda": what a resume compares of the device (see _open_folder)."""
    return "cpu" if str(name) == "cpu" else "cuda"


# --------------------------------------------------------------------------- specs


@dataclass(frozen=True)
class SceneSpec:
    """How a study's random scenes are made (afm.generate.random_scene underneath).

    obstacles  (lo, hi): each scene draws K uniformly in [lo, hi] (integers >= 0); default
               (7, 20) unless ``density`` is given. Give one of obstacles and density.
    density    obstacles per 1000 m² of box floor (x-y area); K ~ Poisson(density·A/1000).
    box        ((x0, y0, z0), (x1, y1, z1)) m: obstacle centres lie inside (x in the middle
               70 %); start and goal on the faces x = x0 and x = x1.
    size       (lo, hi) m: each radius / semi-axis drawn uniformly in [lo, hi].
    shapes     shapes drawn uniformly: sphere, ellipsoid, cone, cylinder, truncated_cone.
    ground     True: centres on the floor z = z0 (standing obstacles); False: anywhere.
    min_gap    None: obstacles may overlap; a number (m, >= 0): bounding spheres keep
               this gap (no overlap). Dense scenes with a gap may fail to generate.
    """

    obstacles: tuple[int, int] | None = None
    density: float | None = None
    box: tuple[tuple[float, float, float], tuple[float, float, float]] = ((0.0, 0.0, 0.0), (40.0, 40.0, 10.0))
    size: tuple[float, float] = (1.5, 5.0)
    shapes: tuple[str, ...] = MIXED
    ground: bool = True
    min_gap: float | None = None

    def __post_init__(self):
        if self.obstacles is not None and self.density is not None:
            raise StudyError("scenes.density", self.density, "None when scenes.obstacles is given (give one of them)")
        if self.density is None:
            ks = DEFAULT_OBSTACLES if self.obstacles is None else self.obstacles
            lo, hi = _pair("scenes.obstacles", ks, lambda n, v: _int(n, v, 0, "obstacle count K"), "of counts")
            if hi < lo or hi > MAX_OBSTACLES:
                raise StudyError("scenes.obstacles", ks,
                                 f"a pair (lo, hi) of counts with 0 <= lo <= hi <= {MAX_OBSTACLES}")
            object.__setattr__(self, "obstacles", (lo, hi))
        else:
            object.__setattr__(
                self, "density", _float("scenes.density", self.density, "obstacles per 1000 m² of floor", lo=0.0)
            )
        try:
            lo3, hi3 = (tuple(float(x) for x in c) for c in self.box)
            ok = len(lo3) == 3 and len(hi3) == 3 and all(map(math.isfinite, lo3 + hi3))
            ok = ok and all(h > l for l, h in zip(lo3, hi3))
            # and so the random scenes' bounds: the box widened by half its span and 10 m each way
            ok = ok and all(h + 0.5 * (h - l) + 10.0 <= LARGEST and l - 0.5 * (h - l) - 10.0 >= -LARGEST
                            for l, h in zip(lo3, hi3))
        except (TypeError, ValueError):
            ok = False
        if not ok:
            raise StudyError("scenes.box", self.box, "((x0, y0, z0), (x1, y1, z1)) in m with x0 < x1, y0 < y1, z0 < z1, "
                             f"the box widened by half its span and 10 m each way (the scenes' bounds) within "
                             f"±{LARGEST:g}")
        object.__setattr__(self, "box", (lo3, hi3))
        if self.density is not None and self.density * self.floor_area_m2 / FLOOR_AREA_UNIT_M2 > MAX_OBSTACLES:
            raise StudyError("scenes.density", self.density,
                             f"at most {MAX_OBSTACLES * FLOOR_AREA_UNIT_M2 / self.floor_area_m2:.4g} obstacles per "
                             f"{FLOOR_AREA_UNIT_M2:g} m² in this box ({self.floor_area_m2:.4g} m² of floor): a mean of "
                             f"at most {MAX_OBSTACLES} obstacles per scene")
        slo, shi = _pair("scenes.size", self.size, lambda n, v: _float(n, v, "m", lo=0.0, strict=True), "in m")
        if shi < slo:
            raise StudyError("scenes.size", self.size, "a pair (lo, hi) in m with 0 < lo <= hi")
        object.__setattr__(self, "size", (slo, shi))
        shapes = (self.shapes,) if isinstance(self.shapes, str) else tuple(self.shapes)
        valid = tuple(s for s in SHAPES if s != "superquadric")
        for s in shapes:
            if s not in valid:
                raise StudyError("scenes.shapes", s, f"one of {', '.join(valid)}")
        if not shapes:
            raise StudyError("scenes.shapes", list(shapes), "at least one shape")
        if len(set(shapes)) != len(shapes):
            raise StudyError("scenes.shapes", list(shapes), "distinct shapes (each is drawn with equal weight)")
        object.__setattr__(self, "shapes", shapes)
        if not isinstance(self.ground, (bool, np.bool_)):
            raise StudyError("scenes.ground", self.ground, "True or False")
        object.__setattr__(self, "ground", bool(self.ground))
        if self.min_gap is not None:
            object.__setattr__(self, "min_gap", _float("scenes.min_gap", self.min_gap, "gap in m", lo=0.0))

    @property
    def floor_area_m2(self) -> float:
        (x0, y0, _), (x1, y1, _) = self.box
        return (x1 - x0) * (y1 - y0)

    def obstacle_count(self, rng: np.random.Generator) -> int:
        """K for one scene, drawn from ``rng`` (the scene's own generator)."""
        if self.density is not None:
            return int(rng.poisson(self.density * self.floor_area_m2 / FLOOR_AREA_UNIT_M2))
        lo, hi = self.obstacles
        return int(rng.integers(lo, hi + 1))

    def generate(self, seed: int, index: int, *, uav: UAV | None = None, planner: Planner | None = None,
                 clearance: float | None = None) -> Scene:
        """Scene ``index`` of a study seeded with ``seed``: the same (seed, index), the same scene.

        clearance (m): start and goal keep this distance from every obstacle (default the
        UAV's safety radius; a study passes the largest D0 among its variants).
        """
        uav = uav or UAV()
        rng = scene_rng(seed, index)
        k = self.obstacle_count(rng)
        place = uav if clearance is None else UAV(speed=uav.speed, safety_radius=max(clearance, uav.safety_radius))
        scene = random_scene(
            rng, k, box=self.box, size=self.size, shapes=self.shapes, ground=self.ground,
            min_gap=self.min_gap, uav=place, planner=planner or Planner(),
        )
        scene = dataclasses.replace(scene, uav=uav, name=f"scenario {index}", source=f"<study seed {seed} scenario {index}>")
        return scene


@dataclass(frozen=True)
class StudySpec:
    """A Monte Carlo study: M scenarios × the planner variants, checked on construction.

    scenarios  M, number of scenarios (integer >= 0)
    seed       study seed (integer >= 0); scenario i's scene is scene_rng(seed, i)
    scenes     SceneSpec: obstacles, density, box, sizes, shapes, overlap
    variants   {key: [values]} over VARIANT_KEYS (formulation, lambda0, rho0, sigma0,
               theta (rad), safety_radius (m), integrator, step (s)); the variants are the
               Cartesian product, in the order the keys are given. Unswept fields come
               from ``planner`` and ``uav``.
    planner    base Planner (step Δt s, max_steps, goal_tolerance m, ...)
    uav        base UAV (speed C m/s, safety radius D0 m)
    thrust     ThrustParams of the constant-thrust fit (default DEFAULT_THRUST)
    device     "cpu", "cuda" or "cuda:N" (Warp device the chunks run on)
    chunk      scenarios per chunk, the unit of work, of retry and of resume (>= 1)
    """

    scenarios: int = 100
    seed: int = 0
    scenes: SceneSpec = field(default_factory=SceneSpec)
    variants: Any = (("formulation", ("afm", "ifds")),)
    planner: Planner = field(default_factory=Planner)
    uav: UAV = field(default_factory=UAV)
    thrust: ThrustParams = DEFAULT_THRUST
    device: str = "cpu"
    chunk: int = 20

    def __post_init__(self):
        _int("scenarios", self.scenarios, 0, "number of scenarios M")
        _int("seed", self.seed, 0, "study seed")
        _int("chunk", self.chunk, 1, "scenarios per chunk")
        object.__setattr__(self, "scenarios", int(self.scenarios))
        object.__setattr__(self, "seed", int(self.seed))
        object.__setattr__(self, "chunk", int(self.chunk))
        if isinstance(self.scenes, dict):
            object.__setattr__(self, "scenes", SceneSpec(**self.scenes))
        if not isinstance(self.scenes, SceneSpec):
            raise StudyError("scenes", self.scenes, "a SceneSpec")
        object.__setattr__(self, "variants", _check_variants(self.variants))
        for name, cls in (("planner", Planner), ("uav", UAV), ("thrust", ThrustParams)):
            if isinstance(getattr(self, name), dict):
                object.__setattr__(self, name, cls(**getattr(self, name)))
            if not isinstance(getattr(self, name), cls):
                raise StudyError(name, getattr(self, name), f"a {cls.__name__}")
        if not isinstance(self.device, str) or not DEVICE_RE.match(self.device):
            raise StudyError("device", self.device, 'a Warp device name: "cpu", "cuda" or "cuda:N"')
        from .paths import check_flight

        for combo in self.variant_params():  # every combination must make a valid planner
            pl, _ = self.variant_planner(combo)
            try:
                check_flight(self.uav.speed, pl.step)
            except ValueError as err:  # caught here rather than in every chunk
                raise StudyError("variants['step']" if "step" in combo else "planner.step", pl.step,
                                 f"a step the tracer holds ({err})") from None

    # ---- variants
    @property
    def variant_keys(self) -> tuple[str, ...]:
        return tuple(k for k, _ in self.variants)

    def variant_params(self) -> list[dict]:
        """One dict {key: value} per variant, in variant order."""
        keys = self.variant_keys
        return [dict(zip(keys, combo)) for combo in itertools.product(*(v for _, v in self.variants))]

    def variant_planner(self, params: dict) -> tuple[Planner, float]:
        """The (planner, safety radius D0 m) of one variant."""
        fields = {k: v for k, v in params.items() if k != "safety_radius"}
        pl = dataclasses.replace(self.planner, **fields)
        return pl, float(params.get("safety_radius", self.uav.safety_radius))

    def variant_names(self) -> list[str]:
        """Short names: the swept values that differ between variants ("afm", "ifds lambda0=0")."""
        multi = [k for k, v in self.variants if len(v) > 1]
        names = []
        for p in self.variant_params():
            parts = [str(p[k]) if k in ("formulation", "integrator") else f"{k}={p[k]:g}" for k in multi]
            names.append(" ".join(parts) or str(p.get("formulation", self.planner.formulation)))
        return names

    @property
    def variant_count(self) -> int:
        return math.prod(len(v) for _, v in self.variants)

    # ---- chunks
    @property
    def chunk_count(self) -> int:
        return -(-self.scenarios // self.chunk)

    def chunk_range(self, c: int) -> range:
        """The scenario indices of chunk ``c``."""
        if not 0 <= c < self.chunk_count:
            raise ValueError(f"chunk must be in [0, {self.chunk_count}), got {c}")
        return range(c * self.chunk, min((c + 1) * self.chunk, self.scenarios))

    # ---- serialisation (the manifest)
    def to_dict(self) -> dict:
        """Plain data (JSON): what the manifest stores and a resume compares."""
        d = dataclasses.asdict(self)
        d["variants"] = {k: list(v) for k, v in self.variants}
        return json.loads(json.dumps(d))

    @classmethod
    def from_dict(cls, data: dict) -> "StudySpec":
        if not isinstance(data, dict):
            raise StudyError(f"a study spec must be a dict (as StudySpec.to_dict writes), got {type(data).__name__}")
        d = dict(data)
        sc = dict(d.pop("scenes", {}))
        for key in ("obstacles", "size", "shapes"):
            if sc.get(key) is not None:
                sc[key] = tuple(sc[key])
        if "box" in sc:
            sc["box"] = tuple(tuple(c) for c in sc["box"])
        return cls(scenes=SceneSpec(**sc), **d)


# --------------------------------------------------------------------------- one scenario


def study_scene(spec: StudySpec, index: int) -> Scene:
    """Scenario ``index``'s scene (deterministic in (spec.seed, index) and spec.scenes)."""
    d0 = max(spec.variant_planner(p)[1] for p in spec.variant_params())
    return spec.scenes.generate(spec.seed, index, uav=spec.uav, planner=spec.planner, clearance=d0)


def _fmt(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, (bool, np.bool_)):
        return "1" if v else "0"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return repr(float(v))  # shortest round-trip form: the text is exact
    return str(v)


def _overlapping_pairs(scene: Scene) -> int:
    obs = scene.obstacles
    return sum(
        1
        for a, b in itertools.combinations(obs, 2)
        if np.linalg.norm(np.subtract(a.center, b.center)) < a.bounding_radius + b.bounding_radius
    )


def run_scenario(spec: StudySpec, index: int, *, device: str | None = None) -> list[dict]:
    """The rows (one per variant, as CSV text fields of COLUMNS) of scenario ``index``.

    All variants of one integrator and step share one sweep launch; the scenario's reached
    paths share one thrust_demand / fit_thrust call (cruise timing at the UAV speed,
    resampled with the base step Δt).
    """
    from .families import sweep
    from .thrust import fit_thrust, fly, thrust_demand

    if not is_integer(index, 0):
        raise ValueError(f"scenario index must be an integer >= 0, got {index!r}")
    t0 = time.perf_counter()
    params = spec.variant_params()
    names = spec.variant_names()
    base = []
    for v, (p, name) in enumerate(zip(params, names)):
        pl, d0 = spec.variant_planner(p)
        base.append({
            "scenario": index, "variant": v, "variant_name": name, "formulation": pl.formulation,
            "lambda0": pl.lambda0, "rho0": pl.rho0, "sigma0": pl.sigma0, "theta_deg": math.degrees(pl.theta),
            "safety_radius_m": d0, "integrator": pl.integrator, "step_s": pl.step,
        })
    try:
        scene = study_scene(spec, index)
    except ValueError:  # the generator could not place the obstacles or the ends
        wall = time.perf_counter() - t0
        return [_row({**b, "status": "no_scene", "success": False, "wall_s": wall}) for b in base]
    straight = float(np.linalg.norm(np.subtract(scene.goal, scene.start)))
    res = sweep(scene, device=device or spec.device, **{k: list(v) for k, v in spec.variants})
    keys = spec.variant_keys
    where = {tuple(pp[k] for k in keys): i for i, pp in enumerate(res.params)}
    order = [where[tuple(p[k] for k in keys)] for p in params]
    paths = [res.path(i) for i in order]
    reached = [v for v, pa in enumerate(paths) if pa.success]
    thrust: dict[int, dict] = {}
    if reached:
        n = max(len(paths[v].points) for v in reached)
        pos = np.full((len(reached), n, 3), np.nan)
        for j, v in enumerate(reached):
            pos[j, : len(paths[v].points)] = paths[v].points
        counts = np.array([len(paths[v].points) for v in reached])
        dem = thrust_demand(pos, counts, spec.planner.step, spec.thrust, timing="cruise", speed=spec.uav.speed)
        fit = fit_thrust(dem, device=device or spec.device)
        flight = fly(fit)
        for j, v in enumerate(reached):
            s = flight.summary(j)
            thrust[v] = {
                "thrust_status": s["status"], "fuel_g": s["fuel_g"], "fuel_continuous_g": s["fuel_continuous_g"],
                "max_deviation_m": s["max_deviation_m"], "rms_deviation_m": s["rms_deviation_m"],
                "switches": s["switches"],
            }
    overlaps = _overlapping_pairs(scene)
    wall = time.perf_counter() - t0
    rows = []
    for v, pa in enumerate(paths):
        rows.append(_row({
            **base[v],
            "obstacles": len(scene.obstacles),
            "overlapping_pairs": overlaps,
            "straight_m": straight,
            "status": pa.status.name,
            "success": pa.success,
            "length_m": pa.length,
            "length_ratio": pa.length / straight if straight > 0 else math.nan,
            "min_clearance_m": pa.min_clearance,
            "highest_z_m": float(pa.highest[2]),
            "max_turn_deg": math.degrees(pa.max_turn),
            "iterations": pa.iterations,
            "flight_time_s": pa.flight_time,
            "projected_steps": pa.projected,
            "nonconverged": pa.nonconverged,
            **thrust.get(v, {}),
            "wall_s": wall,
        }))
    return rows


def _row(values: dict) -> dict:
    return {c: _fmt(values.get(c)) for c in COLUMNS}


def run_chunk(spec: StudySpec, chunk: int, progress: Callable[[int], None] | None = None, *,
              device: str | None = None) -> list[dict]:
    """The rows of every scenario of chunk ``chunk``, sorted by (scenario, variant).

    This is the task a Dask worker runs; ``progress(1)`` is called after each scenario.
    device: the Warp device to run on (default ``spec.device``).
    """
    rows = []
    for i in spec.chunk_range(chunk):
        rows.extend(run_scenario(spec, i, device=device))
        if progress is not None:
            progress(1)
    return rows


# --------------------------------------------------------------------------- files


def _write_atomic(path: str, text: str) -> None:
    """Write ``text`` to a temporary file beside ``path``, sync it, then rename it over."""
    folder, name = os.path.split(path)
    tmp = os.path.join(folder, f".{name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp")
    try:
        with open(tmp, "w", encoding="utf-8", newline="") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def _csv_text(rows: list[dict]) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=COLUMNS, lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    return buf.getvalue()


def load_table(path: str | os.PathLike) -> list[dict]:
    """The rows of a results or chunk CSV, as dicts of text fields."""
    with open(path, encoding="utf-8", newline="") as fh:
        return list(csv.DictReader(fh))


def deterministic(rows: list[dict]) -> list[tuple]:
    """The rows without TIMING_COLUMNS, as tuples: equal for equal specs on any workers."""
    keep = [c for c in COLUMNS if c not in TIMING_COLUMNS]
    return [tuple(r[c] for c in keep) for r in rows]


def _chunk_path(out: str, c: int) -> str:
    return os.path.join(out, "chunks", f"chunk-{c:05d}.csv")


def _failed_path(out: str, c: int) -> str:
    return os.path.join(out, "chunks", f"chunk-{c:05d}.failed.txt")


def _chunk_done(spec: StudySpec, out: str, c: int) -> bool:
    """A chunk file is finished when it has the expected header and one full row for each of
    the chunk's (scenario, variant) pairs (else it is run again and rewritten)."""
    path = _chunk_path(out, c)
    if not os.path.isfile(path):
        return False
    si, vi = COLUMNS.index("scenario"), COLUMNS.index("variant")
    try:
        with open(path, encoding="utf-8", newline="") as fh:
            reader = csv.reader(fh)
            if tuple(next(reader, None) or ()) != COLUMNS:
                return False
            rows = list(reader)
            keys = [(int(row[si]), int(row[vi])) for row in rows]
    except (OSError, csv.Error, UnicodeDecodeError, ValueError, IndexError):
        return False
    return (all(len(row) == len(COLUMNS) for row in rows)
            and sorted(keys) == [(i, v) for i in spec.chunk_range(c) for v in range(spec.variant_count)])


def _device_models(devices: list[str] | None) -> list[str] | None:
    """The distinct GPU model names of CUDA ``devices`` (None for cpu or when unknown)."""
    if not devices or device_kind(devices[0]) == "cpu":
        return None
    import warp as wp

    return sorted({wp.get_device(d).name for d in devices})


def _same_device(spec_dict: dict) -> dict:
    """The spec as a resume compares it: the device reduced to its kind (cpu / cuda)."""
    d = dict(spec_dict)
    if isinstance(d.get("device"), str):
        d["device"] = device_kind(d["device"])
    return d


def _open_folder(spec: StudySpec, out: str, models: list[str] | None = None) -> None:
    """Create the study folder and its manifest, or check an existing one against ``spec``.

    A resume accepts another device or device list of the same kind: cpu for cpu, and
    CUDA devices whose GPU models (``models``, recorded in the manifest as
    ``device_models``) are the ones the folder was started on. Another kind, or other
    GPU models, is refused (float32 results may differ in their last bits).
    """
    from . import __version__

    manifest = os.path.join(out, "manifest.json")
    mine = spec.to_dict()
    if os.path.isfile(manifest):
        try:
            with open(manifest, encoding="utf-8") as fh:
                theirs = json.load(fh)
        except (OSError, json.JSONDecodeError) as err:
            raise StudyError("output folder", out, f"a readable manifest.json ({err})", what="study") from None
        if not isinstance(theirs, dict):
            raise StudyError("output folder", out, f"a manifest.json holding a JSON object (it holds a "
                             f"{type(theirs).__name__})", what="study")
        old_models = theirs.get("device_models")
        if old_models and models and device_kind(spec.device) == "cuda" and sorted(old_models) != sorted(models):
            raise StudyError(
                "output folder", out,
                f"a folder of the same study to resume on the same GPU models; it was run on "
                f"{', '.join(old_models)}, these devices are {', '.join(models)}",
                what="study",
            )
        if theirs.get("format") != MANIFEST_FORMAT or _same_device(theirs.get("spec") or {}) != _same_device(mine):
            old = _same_device(theirs.get("spec") or {})
            mine = _same_device(mine)
            diff = [k for k in sorted(set(old) | set(mine)) if old.get(k) != mine.get(k)]
            what = "; ".join(f"{k}: {json.dumps(old.get(k))} there, {json.dumps(mine.get(k))} here" for k in diff)
            raise StudyError(
                "output folder", out,
                f"a folder of the same study to resume, or a new one; it holds a study with another spec ({what or 'format'})",
                what="study",
            )
    else:
        if os.path.isdir(out) and os.listdir(out):
            raise StudyError("output folder", out, "an empty or new folder (it has files but no manifest.json)", what="study")
        os.makedirs(out, exist_ok=True)
        _write_atomic(manifest, json.dumps(
            {"format": MANIFEST_FORMAT, "afm_version": __version__, "columns": list(COLUMNS), "spec": mine,
             "device_models": models},
            indent=2) + "\n")
    os.makedirs(os.path.join(out, "chunks"), exist_ok=True)
    for name in os.listdir(os.path.join(out, "chunks")):  # left by a run killed mid-write
        if name.startswith(".") and name.endswith(".tmp"):
            try:
                os.remove(os.path.join(out, "chunks", name))
            except OSError:
                pass


# --------------------------------------------------------------------------- progress


class _Progress:
    """A text progress bar on stderr: redrawn in place on a terminal, a line per chunk otherwise."""

    def __init__(self, total: int, done: int, enabled: bool, stream=None):
        self.total, self.done, self.enabled = total, done, enabled
        self.stream = stream or sys.stderr
        self.start = time.perf_counter()
        self.first = done
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.last = 0.0
        self.drawn = -1  # scenarios shown by the last full line

    def add(self, n: int, *, chunk_end: bool = False) -> None:
        self.done += n
        now = time.perf_counter()
        if not self.enabled or (not chunk_end and (not self.tty or now - self.last < 0.1)):
            return
        self.last = now
        self.draw(end="\r" if self.tty else "\n")
        self.drawn = self.done if not self.tty else -1

    def draw(self, end: str) -> None:
        frac = self.done / self.total if self.total else 1.0
        width = 30
        bar = "#" * int(round(frac * width))
        el = time.perf_counter() - self.start
        rate = (self.done - self.first) / el if el > 0 else 0.0
        left = f", ~{(self.total - self.done) / rate:.0f} s left" if rate > 0 and self.done < self.total else ""
        self.stream.write(f"study [{bar:<{width}}] {self.done}/{self.total} scenarios {frac:4.0%} {el:.1f} s{left}{end}")
        self.stream.flush()

    def close(self) -> None:
        if self.enabled and self.drawn != self.done:
            self.draw(end="\n")


# --------------------------------------------------------------------------- running


@dataclass(frozen=True, eq=False)
class StudyResult:
    """What :func:`run_study` did: rows (text fields of COLUMNS, sorted), the summary, the files.

    chunks_run: chunks computed now; chunks_skipped: finished ones found on disk (resume);
    chunks_failed: (chunk, last error) of chunks that failed after their retries (their
    rows are missing: rerun the same study to retry them).
    """

    spec: StudySpec
    out: str
    rows: list
    summary: dict
    files: dict
    chunks_run: tuple
    chunks_skipped: tuple
    chunks_failed: tuple
    elapsed_s: float

    @property
    def complete(self) -> bool:
        return not self.chunks_failed


def _require_dask() -> None:
    """Raise one clear ImportError where dask (an optional extra) is missing."""
    try:
        import dask.distributed  # noqa: F401
    except ImportError:
        raise ImportError(
            "dask is not installed; --workers and --scheduler need it: pip install afm[dask] "
            "(or pip install 'dask[distributed]')"
        ) from None


def _dask_client(workers: int | None, scheduler: str | None):
    """A Dask client and its local cluster (None with a scheduler). Worker processes are
    started with spawn (never forked: the parent may have initialised CUDA)."""
    _require_dask()
    from dask.distributed import Client, LocalCluster

    import logging

    if scheduler:
        try:
            return Client(scheduler, timeout="20s"), None
        except (OSError, TimeoutError) as err:
            raise ConnectionError(f"could not connect to the Dask scheduler at {scheduler!r}: {err}") from None
    import dask

    from .device import THREADS_ENV

    # each worker process its share of the cores for its concurrent CPU launches
    cores = os.cpu_count() or 1
    share = str(max(1, cores // (workers or cores)))
    # spawn is Dask's default (distributed.worker.multiprocessing-method); set it anyway,
    # since forking a parent that initialised CUDA (_warm, resolve_devices) is unsafe.
    with dask.config.set({"distributed.worker.multiprocessing-method": "spawn"}):
        cluster = LocalCluster(
            n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None,
            silence_logs=logging.ERROR, env={THREADS_ENV: share},
        )
    return Client(cluster), cluster


def resolve_devices(devices: str | list[str]) -> list[str]:
    """The Warp device names of a ``--devices`` value: "all" (every CUDA device Warp sees),
    a comma list ("cuda:0,cuda:1", "cpu,cpu") or a list; "cuda" means "cuda:0".

    Every device must be present here and all of one kind (cpu or cuda); a device may be
    listed more than once (that many workers share it). Raises StudyError otherwise.
    """
    from .device import init, resolve_device

    raw = devices
    if isinstance(devices, str):
        devices = [t.strip() for t in devices.split(",") if t.strip()]
    if not isinstance(devices, (list, tuple)) or not devices or not all(isinstance(d, str) for d in devices):
        raise StudyError("devices", raw, '"all" or a non-empty comma list of Warp devices', what="run option")
    if list(devices) == ["all"]:
        import warp as wp

        init()
        found = [str(d) for d in wp.get_cuda_devices()]
        if not found:
            raise StudyError("devices", raw, '"all" to find at least one CUDA device; Warp sees none', what="run option")
        return found
    out = []
    for d in devices:
        if not DEVICE_RE.match(d):
            raise StudyError("devices", raw, 'Warp device names: "all", or a list of cpu, cuda, cuda:N',
                             what="run option")
        try:
            out.append(resolve_device(d))
        except ValueError as err:
            raise StudyError("devices", raw, f"devices present on this machine ({err})", what="run option") from None
    if len({device_kind(d) for d in out}) > 1:
        raise StudyError("devices", raw, "devices of one kind (all cpu or all cuda): the table must not depend "
                         "on which worker ran a chunk", what="run option")
    return out


_PINNED: str | None = None  # the device this worker process is pinned to (set by _worker_device)


def _worker_device(devices: list[str], name: Any = None) -> str:
    """This Dask worker's device: ``devices[int(worker.name)]``. LocalCluster names its
    workers 0..N-1, and a Nanny restarts a dead worker under the same name, so worker i
    keeps device i. The first call also makes it Warp's default device in this process."""
    global _PINNED
    if name is None:
        from dask.distributed import get_worker

        name = get_worker().name
    try:
        i = int(name)
        dev = devices[i]
    except (TypeError, ValueError, IndexError):
        raise RuntimeError(f"worker {name!r} has no device: expected a name 0..{len(devices) - 1}") from None
    if _PINNED != dev:
        import warp as wp

        from .device import init

        init()
        wp.set_device(dev)
        _PINNED = dev
    return dev


def _device_chunk(spec: StudySpec, chunk: int, devices: list[str]) -> tuple[str, list[dict]]:
    """The task of a ``devices`` run: chunk ``chunk`` on this worker's device; (device, rows)."""
    import warp as wp

    dev = _worker_device(devices)
    with wp.ScopedDevice(dev):
        return dev, run_chunk(spec, chunk, device=dev)


def _pin_report(devices: list[str], dask_worker=None) -> tuple:
    """Run on every worker at start (client.run passes ``dask_worker``): pin it and
    return (worker name, device, pid)."""
    return (str(dask_worker.name), _worker_device(devices, dask_worker.name), os.getpid())


def _warm(spec: StudySpec, devices: list[str] | None = None) -> None:
    """Compile (or load from ~/.cache/warp) the kernels a chunk uses, before workers start:
    one tiny sweep (both integrators) and thrust fit per distinct device kind and GPU
    architecture among ``devices`` (default [spec.device]). The cache is shared by processes."""
    from .families import sweep
    from .thrust import fit_thrust, thrust_demand

    seen, todo = set(), []
    for d in devices or [spec.device]:
        if device_kind(d) == "cuda":
            import warp as wp

            key = ("cuda", wp.get_device(d).arch)
        else:
            key = ("cpu",)
        if key not in seen:
            seen.add(key)
            todo.append(d)
    scene = Scene((0.0, 0.0, 1.0), (5.0, 0.0, 1.0), planner=dataclasses.replace(spec.planner, max_steps=20))
    x = np.linspace([0.0, 0.0, 1.0], [5.0, 0.0, 1.0], 6)[None]
    for d in todo:
        sweep(scene, device=d, integrator=list(INTEGRATORS))
        fit_thrust(thrust_demand(x, None, 1.0, spec.thrust, timing="cruise", speed=1.0), device=d)


def run_study(
    spec: StudySpec,
    out: str | os.PathLike,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    devices: str | list[str] | None = None,
    retries: int = 1,
    progress: bool = True,
    plots: bool = True,
) -> StudyResult:
    """Run (or resume) ``spec`` into the folder ``out``; return the rows and the summary.

    workers: None runs every chunk in this process; N >= 1 starts a local Dask cluster of N
    worker processes (one thread each). scheduler: the address of a running Dask
    scheduler ("tcp://host:8786"); its workers need afm installed. retries: how many
    times a chunk that raises is run again (Dask: the task's retries; a worker that dies
    is handled by Dask itself, which reschedules its tasks up to
    ``distributed.scheduler.allowed-failures`` times). devices: "all" (every CUDA device
    Warp sees), "cuda:0,cuda:1", "cpu,cpu" or a list: a local Dask cluster of one worker
    process per listed device, each pinned to its device; the devices must be of
    ``spec.device``'s kind (cpu or cuda). Finished chunk files in ``out`` are skipped; the
    final table is the same whatever the workers, devices and interruptions.
    """
    if not isinstance(spec, StudySpec):
        raise TypeError(f"spec must be a StudySpec, got {type(spec).__name__}")
    if sum(x is not None for x in (workers, scheduler, devices)) > 1:
        raise ValueError("give one of workers, scheduler and devices, not several")
    if workers is not None:
        _int("workers", workers, 1, "Dask worker processes", "run option")
    _int("retries", retries, 0, "retries per chunk", "run option")
    if workers is not None or scheduler is not None or devices is not None:
        _require_dask()
    if scheduler is None:  # the chunks run on this machine: the device must be here
        from .device import resolve_device

        try:
            resolve_device(spec.device)
        except ValueError as err:
            raise StudyError("device", spec.device, f"a device present on this machine ({err})") from None
    if devices is not None:
        devices = resolve_devices(devices)
        if device_kind(devices[0]) != device_kind(spec.device):
            raise StudyError("devices", ",".join(devices), f"{device_kind(spec.device)} devices, the kind of the "
                             f"spec's device {spec.device!r}", what="run option")
    used = devices if devices is not None else (None if scheduler is not None else [spec.device])
    out = os.fspath(out)
    t0 = time.perf_counter()
    _open_folder(spec, out, _device_models(used))
    todo = [c for c in range(spec.chunk_count) if not _chunk_done(spec, out, c)]
    skipped = tuple(c for c in range(spec.chunk_count) if c not in set(todo))
    done_scen = sum(len(spec.chunk_range(c)) for c in skipped)
    bar = _Progress(spec.scenarios, done_scen, progress)
    failed: dict[int, str] = {}
    ran: list[int] = []
    where: dict[int, str] = {}  # chunk -> device that ran it (devices runs)
    pinned: list = []  # (worker name, device, pid) of a devices run

    def finish(c: int, rows) -> None:
        if devices is not None:
            where[c], rows = rows
        _write_atomic(_chunk_path(out, c), _csv_text(rows))
        if os.path.exists(_failed_path(out, c)):
            os.remove(_failed_path(out, c))
        ran.append(c)

    def fail(c: int, message: str) -> None:
        failed[c] = message.strip().splitlines()[-1] if message.strip() else "failed"
        _write_atomic(_failed_path(out, c), message)

    if todo:
        if scheduler is None:  # compile or load the kernels once, outside the timed scenarios
            _warm(spec, devices)
        if workers is None and scheduler is None and devices is None:
            _run_local(spec, todo, retries, bar, finish, fail)
        else:
            _run_dask(spec, todo, workers, scheduler, retries, bar, finish, fail, devices, pinned)
    bar.close()
    rows: list[dict] = []
    for c in range(spec.chunk_count):
        if _chunk_done(spec, out, c):
            rows.extend(load_table(_chunk_path(out, c)))
    rows.sort(key=lambda r: (int(r["scenario"]), int(r["variant"])))
    elapsed = time.perf_counter() - t0
    files = {"manifest": os.path.join(out, "manifest.json"), "table": os.path.join(out, "results.csv"),
             "summary": os.path.join(out, "summary.json")}
    _write_atomic(files["table"], _csv_text(rows))
    summary = summarize(rows, spec)
    summary["run"] = {
        "chunks": spec.chunk_count,
        "chunks_run": len(ran),
        "chunks_skipped": len(skipped),
        "chunks_failed": {str(c): m for c, m in sorted(failed.items())},
        "complete": not failed and len(rows) == spec.scenarios * spec.variant_count,
        "workers": workers,
        "scheduler": scheduler,
        "devices": devices,
        "workers_pinned": [list(p) for p in pinned] or None,  # [worker name, device, pid]
        "chunk_devices": {str(c): d for c, d in sorted(where.items())} or None,
        "elapsed_s": elapsed,
    }
    _write_atomic(files["summary"], json.dumps(summary, indent=2, allow_nan=False) + "\n")
    if plots:
        files.update(plot_summary(summary, rows, out))
    return StudyResult(spec, out, rows, summary, files, tuple(sorted(ran)), skipped,
                       tuple(sorted(failed.items())), elapsed)


def _run_local(spec, todo, retries, bar, finish, fail) -> None:
    pause = float(os.environ.get(PAUSE_ENV, "0") or 0)
    for c in todo:
        for attempt in range(retries + 1):
            counted = [0]

            def tick(n, counted=counted):
                counted[0] += n
                bar.add(n)

            try:
                rows = run_chunk(spec, c, tick)
            except Exception:  # noqa: BLE001 - a failed chunk is recorded, the study goes on
                bar.add(-counted[0])
                if attempt == retries:
                    fail(c, f"chunk {c} failed after {retries + 1} attempt(s):\n{traceback.format_exc()}")
                    bar.add(0, chunk_end=True)
                continue
            finish(c, rows)
            bar.add(0, chunk_end=True)
            break
        if pause > 0:
            time.sleep(pause)


def _run_dask(spec, todo, workers, scheduler, retries, bar, finish, fail, devices=None, pinned=None) -> None:
    # local workers load the kernels from ~/.cache/warp, which _warm filled in this process
    client, cluster = _dask_client(len(devices) if devices is not None else workers, scheduler)
    try:
        from dask.distributed import as_completed

        if devices is not None:  # pin every worker now (fails early on a bad device)
            client.wait_for_workers(len(devices))
            report = client.run(_pin_report, devices)
            pinned.extend(sorted(report.values(), key=lambda r: int(r[0])))
        tag = uuid.uuid4().hex[:8]
        futures = {}
        for c in todo:
            key = f"afm-study-{tag}-chunk-{c}"
            if devices is None:
                fut = client.submit(run_chunk, spec, c, key=key, retries=retries, pure=False)
            else:  # any worker may take any chunk; it runs on that worker's device
                fut = client.submit(_device_chunk, spec, c, devices, key=key, retries=retries, pure=False)
            futures[fut] = c
        for fut in as_completed(list(futures)):
            c = futures[fut]
            try:
                rows = fut.result()
            except Exception as err:  # noqa: BLE001 - includes KilledWorker
                tb = "".join(traceback.format_exception(type(err), err, err.__traceback__))
                fail(c, f"chunk {c} failed on Dask after {retries} retries:\n{tb}")
                bar.add(0, chunk_end=True)
                continue
            finish(c, rows)
            bar.add(len(spec.chunk_range(c)), chunk_end=True)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


# --------------------------------------------------------------------------- summary


def wilson_interval(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """The Wilson score interval of a binomial proportion (95 % for the default z)."""
    if not 0 <= successes <= max(n, 0):
        raise ValueError(f"wilson_interval needs 0 <= successes <= n, got successes={successes!r}, n={n!r}")
    if n <= 0:
        return (0.0, 1.0)
    p = successes / n
    den = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z / den * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return (max(0.0, centre - half), min(1.0, centre + half))


def _num(text: str) -> float:
    try:
        return float(text)
    except (TypeError, ValueError):
        return math.nan


def _stats(values: list[float]) -> dict:
    a = np.asarray([v for v in values if math.isfinite(v)], dtype=np.float64)
    out: dict[str, Any] = {"n": int(a.size)}
    if a.size:
        out["mean"] = float(a.mean())
        for q, v in zip(QUANTILES, np.quantile(a, QUANTILES)):
            out["median" if q == 0.5 else f"q{int(round(q * 100)):02d}"] = float(v)
    return out


def summarize(rows: list[dict], spec: StudySpec) -> dict:
    """The JSON summary of a table: per variant, its success rate with a 95 % Wilson
    interval over the scenarios planned, status counts, and median / quantiles /
    mean of each metric over its reached paths (non-finite values left out)."""
    names = spec.variant_names()
    params = spec.variant_params()
    variants = []
    for v, (name, p) in enumerate(zip(names, params)):
        mine = [r for r in rows if int(r["variant"]) == v]
        planned = [r for r in mine if r["status"] != "no_scene"]
        ok = [r for r in planned if r["success"] == "1"]
        k, n = len(ok), len(planned)
        lo, hi = wilson_interval(k, n)
        status: dict[str, int] = {}
        for r in mine:
            status[r["status"]] = status.get(r["status"], 0) + 1
        thrust: dict[str, int] = {}
        for r in ok:
            thrust[r["thrust_status"]] = thrust.get(r["thrust_status"], 0) + 1
        variants.append({
            "variant": v,
            "name": name,
            "params": p,
            "scenarios": n,
            "successes": k,
            "success_rate": k / n if n else None,
            "success_ci95": [lo, hi],
            "status_counts": status,
            "thrust_status_counts": thrust,
            "metrics_of_reached": {m: _stats([_num(r[m]) for r in ok]) for m in METRICS},
        })
    obstacles = [_num(r["obstacles"]) for r in rows if int(r["variant"]) == 0 and r["status"] != "no_scene"]
    return {
        "spec": spec.to_dict(),
        "variant_names": names,
        "rows": len(rows),
        "scenarios": spec.scenarios,
        "scenarios_in_table": len({r["scenario"] for r in rows}),
        "no_scene": sum(1 for r in rows if int(r["variant"]) == 0 and r["status"] == "no_scene"),
        "obstacles": _stats(obstacles),
        "obstacle_density_per_1000m2": _stats(
            [k * FLOOR_AREA_UNIT_M2 / spec.scenes.floor_area_m2 for k in obstacles]
        ),
        "scenario_wall_s": _stats([_num(r["wall_s"]) for r in rows if int(r["variant"]) == 0]),
        "variants": variants,
        "notes": (
            "success_ci95: Wilson score interval, z = 1.96, over the scenarios whose scene was generated; "
            "metrics_of_reached: over the variant's reached paths, non-finite values left out; "
            "quantiles by linear interpolation (numpy default)"
        ),
    }


def plot_summary(summary: dict, rows: list[dict], out: str | os.PathLike) -> dict:
    """Write success.png (rate with 95 % Wilson bars per variant) and length_ratio.png
    (distribution of length / straight line over reached paths, per variant); matplotlib
    Agg, figures closed. Returns {"success_plot": path, "length_plot": path}."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    out = os.fspath(out)
    vs = summary["variants"]
    names = [v["name"] for v in vs]
    x = np.arange(len(vs))
    files = {}

    fig = Figure(figsize=(max(4.0, 1.2 * len(vs) + 2), 3.6), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    rate = np.array([v["success_rate"] if v["success_rate"] is not None else np.nan for v in vs])
    lo = np.array([v["success_ci95"][0] for v in vs])
    hi = np.array([v["success_ci95"][1] for v in vs])
    r0 = np.nan_to_num(rate)
    ax.bar(x, r0, color="#4c78a8", alpha=0.8)
    ax.errorbar(x, r0, yerr=[np.clip(r0 - lo, 0, None), np.clip(hi - r0, 0, None)], fmt="none", ecolor="k", capsize=5)
    for xi, v in zip(x, vs):
        ax.text(xi, 0.02, f"{v['successes']}/{v['scenarios']}", ha="center", va="bottom", fontsize=8, color="w")
    ax.set_xticks(x, names, rotation=20 if len(vs) > 3 else 0)
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("success rate (reached goal)")
    ax.set_title(f"{summary['scenarios_in_table']} scenarios, 95 % Wilson intervals")
    files["success_plot"] = os.path.join(out, "success.png")
    fig.savefig(files["success_plot"], dpi=120)

    fig = Figure(figsize=(max(4.0, 1.2 * len(vs) + 2), 3.6), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    data = []
    for v in range(len(vs)):
        d = [_num(r["length_ratio"]) for r in rows if int(r["variant"]) == v and r["success"] == "1"]
        data.append([t for t in d if math.isfinite(t)] or [np.nan])
    ax.boxplot(data, positions=x, widths=0.5, showfliers=True)
    ax.set_xticks(x, names, rotation=20 if len(vs) > 3 else 0)
    ax.set_ylabel("path length / straight line (1)")
    ax.set_title("reached paths: length ratio")
    files["length_plot"] = os.path.join(out, "length_ratio.png")
    fig.savefig(files["length_plot"], dpi=120)
    return files


# --------------------------------------------------------------------------- command line


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (exit code 2)."""

    def error(self, message):  # noqa: D401
        self.exit(2, f"{self.prog}: error: {message}\n")


def _list(kind):
    def parse(text: str):
        items = [t.strip() for t in text.split(",") if t.strip()]
        if not items:
            raise argparse.ArgumentTypeError(f"expected a comma-separated list, got {text!r}")
        try:
            return [kind(t) for t in items]
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a comma-separated list of {kind.__name__}, got {text!r}")

    return parse


def _range(kind):
    pat = re.compile(r"^\s*(-?[0-9.eE+]+)\s*(?:(?:-|:|\.\.)\s*(-?[0-9.eE+]+))?\s*$")

    def parse(text: str):
        m = pat.match(text)
        try:
            if not m:
                raise ValueError
            lo = kind(m.group(1))
            return (lo, kind(m.group(2)) if m.group(2) is not None else lo)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected N or LO-HI ({kind.__name__}), got {text!r}") from None

    return parse


def _box(text: str):
    try:
        v = [float(t) for t in text.split(",")]
    except ValueError:
        v = []
    if len(v) != 6:
        raise argparse.ArgumentTypeError(f"expected x0,y0,z0,x1,y1,z1 (m), got {text!r}")
    return (tuple(v[:3]), tuple(v[3:]))


def build_parser(prog: str = "afm study") -> argparse.ArgumentParser:
    """The argument parser of the study command (every option with its unit)."""
    p = _Parser(
        prog=prog,
        description="Monte Carlo study: M random scenes × planner variants, one CSV row per pair; "
        "resumable; optionally on a Dask cluster. See docs/studies.md.",
    )
    g = p.add_argument_group("scenarios")
    g.add_argument("--scenarios", type=int, default=100, metavar="M", help="number of scenarios M (default 100)")
    g.add_argument("--seed", type=int, default=0, help="study seed; scene i comes from (seed, i) (default 0)")
    k = g.add_mutually_exclusive_group()
    k.add_argument("--obstacles", type=_range(int), default=None, metavar="K|LO-HI",
                   help="obstacles per scene, drawn uniformly in LO..HI (count; default 7-20)")
    k.add_argument("--density", type=float, default=None, metavar="D",
                   help="instead of --obstacles: K ~ Poisson(D · floor area / 1000 m²) (obstacles per 1000 m²)")
    g.add_argument("--box", type=_box, default=((0.0, 0.0, 0.0), (40.0, 40.0, 10.0)), metavar="x0,y0,z0,x1,y1,z1",
                   help="box of obstacle centres (m; start at x0, goal at x1; default 0,0,0,40,40,10)")
    g.add_argument("--size", type=_range(float), default=(1.5, 5.0), metavar="LO-HI",
                   help="obstacle radii / semi-axes drawn in LO..HI (m; default 1.5-5)")
    g.add_argument("--shapes", type=_list(str), default=list(MIXED), metavar="LIST",
                   help=f"obstacle shapes drawn uniformly (default {','.join(MIXED)})")
    g.add_argument("--min-gap", type=float, default=None, metavar="M",
                   help="keep obstacles' bounding spheres this far apart (m); omitted: overlap allowed")
    g.add_argument("--airborne", action="store_true",
                   help="obstacle centres anywhere in the box (default: standing on its floor)")
    v = p.add_argument_group("planner variants (comma lists; the variants are their Cartesian product)")
    v.add_argument("--variants", type=_list(str), default=["afm", "ifds"], metavar="LIST",
                   help="formulations: afm, ifds (default afm,ifds)")
    v.add_argument("--lambda0", type=_list(float), metavar="LIST", help="saturation threshold λ0 (dimensionless)")
    v.add_argument("--rho0", type=_list(float), metavar="LIST", help="repulsive parameter ρ0 (dimensionless)")
    v.add_argument("--sigma0", type=_list(float), metavar="LIST", help="tangential parameter σ0 (dimensionless)")
    v.add_argument("--theta-deg", type=_list(float), metavar="LIST", help="IFDS tangent angle θ (degrees)")
    v.add_argument("--safety-radius", type=_list(float), metavar="LIST", help="safety radius D0 (m; default 0.5)")
    v.add_argument("--integrator", type=_list(str), metavar="LIST", help="euler, rk4 (default euler)")
    v.add_argument("--step", type=_list(float), metavar="LIST", help="integration step Δt (s; default 1)")
    v.add_argument("--max-steps", type=int, default=500, metavar="N", help="step cap per path (steps; default 500)")
    v.add_argument("--goal-tolerance", type=float, default=0.5, metavar="M", help="reach radius (m; default 0.5)")
    v.add_argument("--speed", type=float, default=1.0, metavar="C", help="UAV cruise speed C (m/s; default 1)")
    t = p.add_argument_group("thrust fit (of every reached path, cruise timing at the UAV speed)")
    d = DEFAULT_THRUST
    t.add_argument("--mass", type=float, default=d.mass_kg, metavar="KG", help=f"vehicle mass m (kg; default {d.mass_kg:g})")
    t.add_argument("--thrust-max", type=float, default=d.thrust_max_N, metavar="N",
                   help=f"maximum thrust per axis F̂ (N; default {d.thrust_max_N:g})")
    t.add_argument("--levels", type=int, default=d.levels, metavar="N",
                   help=f"thrust levels N (count; default {d.levels})")
    t.add_argument("--interval", type=float, default=d.interval_s, metavar="S",
                   help=f"switching interval ΔT (s; default {d.interval_s:g})")
    t.add_argument("--threshold", type=float, default=d.threshold_Ns, metavar="NS",
                   help=f"compensation threshold γ (N·s; default {d.threshold_Ns:g})")
    t.add_argument("--mass-flow", type=float, default=d.mass_flow_gps, metavar="GPS",
                   help=f"propellant flow at full thrust p0 (g/s; default {d.mass_flow_gps:g})")
    r = p.add_argument_group("running")
    r.add_argument("-o", "--out", required=True, metavar="DIR",
                   help="study folder: chunk files, results.csv, summary.json, plots; rerun to resume")
    w = r.add_mutually_exclusive_group()
    w.add_argument("--workers", type=int, default=None, metavar="N",
                   help="run on a local Dask cluster of N worker processes, 1 thread each (needs dask)")
    w.add_argument("--scheduler", default=None, metavar="ADDR",
                   help="run on the Dask cluster at ADDR, e.g. tcp://host:8786 (needs dask; workers need afm)")
    w.add_argument("--devices", default=None, metavar="LIST",
                   help="one local Dask worker per device, pinned to it: cuda:0,cuda:1, all (every CUDA "
                   "device), or cpu,cpu (needs dask)")
    r.add_argument("--device", default=None,
                   help="Warp device: cpu, cuda, cuda:N (default cpu; with --devices, the first listed)")
    r.add_argument("--chunk", type=int, default=20, metavar="N",
                   help="scenarios per chunk: the unit of work, retry and resume (count; default 20)")
    r.add_argument("--retries", type=int, default=1, metavar="N",
                   help="times a chunk that raises is run again before it is recorded as failed (default 1)")
    r.add_argument("--quiet", action="store_true", help="no progress bar on stderr")
    r.add_argument("--no-plots", action="store_true", help="skip success.png and length_ratio.png")
    return p


def spec_from_args(args: argparse.Namespace) -> StudySpec:
    """The StudySpec of parsed command-line arguments (raises StudyError / ValueError)."""
    variants: dict[str, list] = {"formulation": args.variants}
    for key, opt in (("lambda0", "lambda0"), ("rho0", "rho0"), ("sigma0", "sigma0"), ("theta", "theta_deg"),
                     ("safety_radius", "safety_radius"), ("integrator", "integrator"), ("step", "step")):
        vals = getattr(args, opt)
        if vals is not None:
            if key == "theta" and any(not -360.0 <= x <= 360.0 for x in vals):
                raise ValueError(f"--theta-deg: got {vals}; expected degrees in [-360, 360]")
            variants[key] = [math.radians(x) for x in vals] if key == "theta" else vals
    scenes = SceneSpec(
        obstacles=args.obstacles, density=args.density, box=args.box, size=args.size, shapes=tuple(args.shapes),
        ground=not args.airborne, min_gap=args.min_gap,
    )
    planner = Planner(max_steps=args.max_steps, goal_tolerance=args.goal_tolerance)
    uav = UAV(speed=args.speed)
    thrust = ThrustParams(
        mass_kg=args.mass, thrust_max_N=args.thrust_max, levels=args.levels, interval_s=args.interval,
        threshold_Ns=args.threshold, mass_flow_gps=args.mass_flow,
    )
    return StudySpec(
        scenarios=args.scenarios, seed=args.seed, scenes=scenes, variants=variants, planner=planner, uav=uav,
        thrust=thrust, device=_cli_device(args), chunk=args.chunk,
    )


def _cli_device(args: argparse.Namespace) -> str:
    """--device, else the first of --devices ("cuda" for all), else cpu."""
    if args.device is not None:
        return args.device
    devices = getattr(args, "devices", None)
    if devices:
        first = devices.split(",")[0].strip()
        return "cuda" if first == "all" else (first or "cpu")
    return "cpu"


def _report(res: StudyResult, stream) -> None:
    s = res.summary
    stream.write(
        f"{len(res.rows)} rows ({s['scenarios_in_table']} scenarios × {res.spec.variant_count} variants) in "
        f"{res.elapsed_s:.1f} s; chunks run {len(res.chunks_run)}, skipped {len(res.chunks_skipped)}, "
        f"failed {len(res.chunks_failed)}\n"
    )
    for v in s["variants"]:
        lr = v["metrics_of_reached"]["length_ratio"]
        rate = "n/a" if v["success_rate"] is None else f"{v['success_rate']:.3f}"
        med = f"{lr['median']:.4f}" if "median" in lr else "n/a"
        stream.write(
            f"  {v['name']:<24} success {v['successes']}/{v['scenarios']} = {rate} "
            f"[{v['success_ci95'][0]:.3f}, {v['success_ci95'][1]:.3f}]  median length ratio {med}\n"
        )
    for key in ("table", "summary", "success_plot", "length_plot"):
        if key in res.files:
            stream.write(f"  {key}: {res.files[key]}\n")


def main(argv: list[str] | None = None) -> int:
    """``afm study`` / ``python -m afm.studies``: run or resume a study; returns the exit code
    (0 done, 1 some chunks failed (rerun to retry them), 2 bad arguments or set-up)."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help (0) or a parse error (2), already printed
        return int(exc.code or 0)
    err = sys.stderr
    try:
        if args.devices is not None:
            resolve_devices(args.devices)  # first: its error names --devices, not the spec's device taken from it
        spec = spec_from_args(args)
        res = run_study(spec, args.out, workers=args.workers, scheduler=args.scheduler, devices=args.devices,
                        retries=args.retries, progress=not args.quiet, plots=not args.no_plots)
    except (ValueError, TypeError, ImportError, ConnectionError) as exc:
        err.write(f"{parser.prog}: error: {' '.join(str(exc).split())}\n")
        return 2
    except OSError as exc:  # e.g. an output folder that cannot be made or written
        where = f"{exc.filename!r}: " if getattr(exc, "filename", None) else ""
        err.write(f"{parser.prog}: error: {where}{exc.strerror or exc}\n")
        return 2
    except KeyboardInterrupt:
        err.write(f"\n{parser.prog}: interrupted; finished chunks are kept in {args.out}: rerun to resume\n")
        return 130
    _report(res, sys.stdout)
    if res.chunks_failed:
        for c, m in res.chunks_failed:
            err.write(f"{parser.prog}: chunk {c} failed: {m}\n")
        err.write(f"{parser.prog}: {len(res.chunks_failed)} chunk(s) failed; rerun the same command to retry them\n")
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
