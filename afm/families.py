"""Path families: parameter sweeps and seed sets traced in batched launches.

A family is every combination of the swept values (a Cartesian product) for every seed.
Field parameters (formulation, lambda0, rho0, sigma0, theta, safety_radius) vary per
seed inside one launch; integrator and step vary between launches, one per combination.

>>> fam = afm.sweep(scene, lambda0=[0.5, 0.2, 0.05, 0.0], formulation=["afm", "ifds"])
>>> for p in fam.paths(): print(p.params, p.status.name, p.length)
"""

from __future__ import annotations

import itertools

import numpy as np

from .device import require_memory
from .field import check_point, check_points
from .paths import TraceResult, trace_batch
from .scene import UAV, Planner, Scene, check_scene, is_integer, is_real

__all__ = ["sweep", "grid_seeds", "box_seeds", "streamline_field", "FIELD_KEYS", "LAUNCH_KEYS"]

SEED_BYTES = 100  # host memory (B) per seed while a grid is built (the float64 grid and its temporaries)
FIELD_KEYS = ("formulation", "lambda0", "rho0", "sigma0", "theta", "safety_radius")
LAUNCH_KEYS = ("integrator", "step")


def grid_seeds(origin, u, v, shape: tuple[int, int]) -> np.ndarray:
    """Seeds on a regular grid over a plane: origin + i u/(nu-1) + j v/(nv-1) (m), (nu·nv, 3);
    a count of 1 along an axis puts its one row at the origin (i = 0)."""
    if not isinstance(shape, (tuple, list, np.ndarray)) or len(shape) != 2 or not all(is_integer(x, 1) for x in shape):
        raise ValueError(f"expected shape (nu, nv) of two integers >= 1 for 'shape', but got {shape!r}")
    nu, nv = int(shape[0]), int(shape[1])
    require_memory(nu * nv * SEED_BYTES, "cpu", f"a {nu}x{nv} seed grid needs", "a smaller shape")
    o, u, v = (check_point(a, name) for a, name in ((origin, "origin"), (u, "u"), (v, "v")))
    a = np.linspace(0.0, 1.0, nu) if nu > 1 else np.zeros(1)
    b = np.linspace(0.0, 1.0, nv) if nv > 1 else np.zeros(1)
    A, B = np.meshgrid(a, b, indexing="ij")
    return (o + A.reshape(-1, 1) * u + B.reshape(-1, 1) * v).astype(np.float64)


def box_seeds(rng: np.random.Generator, lo, hi, count: int) -> np.ndarray:
    """``count`` seeds uniformly in the box [lo, hi] (m)."""
    if not callable(getattr(rng, "uniform", None)):
        raise TypeError(f"rng must be a NumPy random generator (np.random.default_rng(seed)), got {type(rng).__name__}")
    if not is_integer(count, 0):
        raise ValueError(f"count must be an integer >= 0, got {count!r}")
    lo, hi = check_point(lo, "lo"), check_point(hi, "hi")
    if np.any(hi < lo):
        raise ValueError(f"box_seeds needs lo <= hi on every axis, got lo={lo.tolist()}, hi={hi.tolist()}")
    return rng.uniform(lo, hi, size=(count, 3))


def _values(name, vals):
    vals = list(vals) if isinstance(vals, (list, tuple, np.ndarray)) else [vals]
    if not vals:
        raise ValueError(f"sweep over {name!r} needs at least one value")
    return vals


def sweep(
    scene: Scene,
    seeds=None,
    *,
    device: str | None = None,
    max_steps: int | None = None,
    goal_tolerance: float | None = None,
    **swept,
) -> TraceResult:
    """Trace every combination of the swept parameters for every seed.

    ``swept``: lists of values for any of FIELD_KEYS (formulation, lambda0, rho0, sigma0,
    theta in rad, safety_radius in m) and LAUNCH_KEYS (integrator, step in s), a scalar
    being a list of one. Seeds (S, 3) m default to the scene's start. The result's
    ``params`` holds one dict per path naming its values and its seed index; paths are
    ordered variant-major.
    """
    check_scene(scene)
    for key in swept:
        if key not in FIELD_KEYS + LAUNCH_KEYS:
            raise ValueError(f"cannot sweep {key!r}; valid: {', '.join(FIELD_KEYS + LAUNCH_KEYS)}")
    pts = check_points(np.asarray([scene.start]) if seeds is None else seeds, "seeds")
    base = scene.planner
    caps = {k: v for k, v in (("max_steps", max_steps), ("goal_tolerance", goal_tolerance)) if v is not None}
    if caps:
        base = scene.replace(planner=caps).planner  # SceneError for a bad value
    launch_names = [k for k in LAUNCH_KEYS if k in swept]
    field_names = [k for k in FIELD_KEYS if k in swept]
    launch_combos = list(itertools.product(*(_values(k, swept[k]) for k in launch_names))) or [()]
    field_combos = list(itertools.product(*(_values(k, swept[k]) for k in field_names))) or [()]
    parts = []
    for lc in launch_combos:
        lkw = dict(zip(launch_names, lc))
        variants, params, vos, seed_rows = [], [], [], []
        for vi, fc in enumerate(field_combos):
            fkw = dict(zip(field_names, fc))
            # a positive finite number (SceneError); a seed inside a shell ends "collided"
            d0 = UAV(scene.uav.speed, fkw.pop("safety_radius", scene.uav.safety_radius)).safety_radius
            pl = Planner(**{**base.__dict__, **fkw, **lkw})
            variants.append((pl, d0))
            for si in range(len(pts)):
                params.append({**lkw, **dict(zip(field_names, fc)), "seed": si})
                vos.append(vi)
                seed_rows.append(pts[si])
        pl0 = variants[0][0]
        parts.append(
            trace_batch(
                scene,
                np.asarray(seed_rows).reshape(-1, 3),
                variants,
                np.asarray(vos, dtype=np.int32),
                integrator=pl0.integrator,
                step=pl0.step,
                max_steps=base.max_steps,
                goal_tolerance=base.goal_tolerance,
                device=device,
                params=tuple(params),
            )
        )
    return _concat(parts)


def _concat(parts: list[TraceResult]) -> TraceResult:
    if len(parts) == 1:
        return parts[0]
    cap = max(p.points.shape[1] for p in parts)

    def pad(a, fill):
        out = np.full((a.shape[0], cap) + a.shape[2:], fill, dtype=a.dtype)
        out[:, : a.shape[1]] = a
        return out

    return TraceResult(
        points=np.concatenate([pad(p.points, np.nan) for p in parts]),
        times=np.concatenate([pad(p.times, np.nan) for p in parts]),
        count=np.concatenate([p.count for p in parts]),
        status=np.concatenate([p.status for p in parts]),
        info=np.concatenate([p.info for p in parts]),
        min_clearance=np.concatenate([p.min_clearance for p in parts]),
        nonconverged=np.concatenate([p.nonconverged for p in parts]),
        projected=np.concatenate([p.projected for p in parts]),
        max_steps=max(p.max_steps for p in parts),
        stall_window=parts[0].stall_window,
        stall_progress=parts[0].stall_progress,
        params=tuple(itertools.chain.from_iterable(p.params for p in parts)),
    )


def streamline_field(
    scene: Scene,
    *,
    plane: str = "z",
    offset: float | None = None,
    shape: tuple[int, int] = (100, 100),
    device: str | None = None,
    **overrides,
) -> tuple[np.ndarray, TraceResult]:
    """Streamlines from a regular seed grid over a plane of the scene's bounds, one launch.

    plane: "x", "y" or "z", the axis normal to the seed plane; offset: its coordinate (m),
    default the start's. Seeds inside a safety shell end at once with status ``collided``.
    Returns (seeds (nu·nv, 3), TraceResult).
    """
    from .paths import trace

    if plane not in ("x", "y", "z"):
        raise ValueError(f"plane must be 'x', 'y' or 'z' (the axis normal to the seed plane), got {plane!r}")
    axis = "xyz".index(plane)
    lo, hi = np.asarray(check_scene(scene).bounds[0], float), np.asarray(scene.bounds[1], float)
    o = lo.copy()
    if offset is not None and (not is_real(offset) or not lo[axis] <= offset <= hi[axis]):
        raise ValueError(f"offset must be a number (m) within the bounds {lo[axis]:g}..{hi[axis]:g} on {plane}, "
                         f"got {offset!r}")
    o[axis] = scene.start[axis] if offset is None else float(offset)
    others = [a for a in range(3) if a != axis]
    u = np.zeros(3)
    v = np.zeros(3)
    u[others[0]] = hi[others[0]] - lo[others[0]]
    v[others[1]] = hi[others[1]] - lo[others[1]]
    # keep seeds strictly inside the bounds
    eps = 1e-6 * (u + v)
    seeds = grid_seeds(o + eps, u - 2 * eps, v - 2 * eps, shape)
    return seeds, trace(scene, seeds, device=device, **overrides)
