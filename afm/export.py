"""Export a scene and its planned paths: meshes (GLB, PLY) through trimesh, waypoints (CSV, JSON).

Obstacles become closed triangle meshes sampled on their parametric surface
(docs/method.md §1, :func:`afm.reference.surface_point`), with the meridian sampled from
*both* charts (P for caps and tips, S for walls) so that a cylinder with f = 10 keeps its
sharp rims. Paths become tubes (triangle meshes) in GLB and PLY, plus line strips in GLB.

>>> scene = afm.load_scene("scenes/table1.toml")
>>> path = afm.plan(scene)
>>> write_glb(scene, [path], "out/scene.glb", labels=["afm"])
>>> write_paths_csv([path], "out/paths.csv"); write_paths_json([path], "out/paths.json")

Units: metres and seconds throughout; the files carry no unit of their own (1 unit = 1 m).
"""

from __future__ import annotations

import csv
import json
import math
import os
from collections.abc import Sequence

import numpy as np
import trimesh

from . import reference
from .device import require_memory
from .paths import Path, TraceResult
from .scene import Obstacle, Scene

__all__ = [
    "surface_grid",
    "obstacle_mesh",
    "path_tube",
    "scene_meshes",
    "write_glb",
    "write_ply",
    "write_paths_csv",
    "write_paths_json",
    "write_paths_npz",
    "as_paths",
    "path_record",
    "jsonable",
    "OBSTACLE_RGBA",
    "PATH_RGBA",
    "CSV_COLUMNS",
]

OBSTACLE_RGBA = (150, 150, 160, 255)  # obstacle meshes: light grey
PATH_RGBA = ((214, 39, 40, 255), (31, 119, 180, 255), (44, 160, 44, 255), (255, 127, 14, 255),
             (148, 103, 189, 255), (140, 86, 75, 255), (227, 119, 194, 255), (127, 127, 127, 255))  # tab10 order, red first
CSV_COLUMNS = ("path", "index", "t_s", "x_m", "y_m", "z_m")
MESH_BYTES = 400  # host memory (B) per obstacle-mesh vertex while a scene is built and written (trimesh, GLB, PLY)
POLE_EPS = 1e-9  # meridian radius r (dimensionless) below which a ring is a single pole vertex


# --------------------------------------------------------------------------- obstacle surfaces


def _meridian(obstacle: Obstacle, count: int, zeta_min: float) -> list[tuple[str, float, float, float]]:
    """``count`` meridian samples (chart, t, ζ, r), from ζ = zeta_min up to the top pole.

    Dense samples of both charts are merged, sorted by ζ, and ``count`` of them are picked
    at equal arc length of the profile in metres, so that walls, rims and caps all get
    their share. Every sample is an exact chart point.
    """
    a, b, c = obstacle.axes
    f = obstacle.exponents[2]
    k = obstacle.taper
    dense = max(8 * count, 400) | 1  # odd: w = 0 (the rim of a cone, the crease of a truncated cone) is a sample
    w = np.linspace(-1.0, 1.0, dense)
    v = np.linspace(-0.5 * math.pi, 0.5 * math.pi, dense)
    zs = w
    rs = np.sqrt(np.maximum(1.0 - np.abs(w) ** (2.0 * f), 0.0))
    sv = np.sin(v)
    zp = np.sign(sv) * np.abs(sv) ** (1.0 / f)
    rp = np.cos(v)
    chart = np.array(["S"] * dense + ["P"] * dense)
    t = np.concatenate([w, v])
    zeta = np.concatenate([zs, zp])
    r = np.concatenate([rs, rp])
    keep = zeta >= zeta_min
    chart, t, zeta, r = chart[keep], t[keep], zeta[keep], r[keep]
    if zeta_min > -1.0:  # the cut plane, exactly (chart S: ζ = w)
        chart = np.append(chart, "S")
        t = np.append(t, zeta_min)
        zeta = np.append(zeta, zeta_min)
        r = np.append(r, math.sqrt(max(1.0 - abs(zeta_min) ** (2.0 * f), 0.0)))
    order = np.argsort(zeta, kind="stable")
    chart, t, zeta, r = chart[order], t[order], zeta[order], r[order]
    xy = r * max(a, b) * (1.0 + k * np.minimum(np.abs(zeta), 1.0))
    seg = np.hypot(np.diff(xy), c * np.diff(zeta))
    fresh = np.concatenate([[True], seg > 1e-9 * max(a, b, c)])  # drop repeats of a point
    chart, t, zeta, r, xy = chart[fresh], t[fresh], zeta[fresh], r[fresh], xy[fresh]
    seg = np.hypot(np.diff(xy), c * np.diff(zeta))
    s = np.concatenate([[0.0], np.cumsum(seg)])
    pick = np.unique(np.searchsorted(s, np.linspace(0.0, s[-1], count), side="left").clip(0, len(s) - 1))
    rim = np.flatnonzero((zeta == 0.0) & (chart == "S"))
    pick = np.unique(np.concatenate([[0], pick, rim, [len(s) - 1]]))
    return [(str(chart[i]), float(t[i]), float(zeta[i]), float(r[i])) for i in pick]


def surface_grid(
    obstacle: Obstacle, *, azimuths: int = 48, meridians: int = 48, z_min: float | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Points on an obstacle's surface: (M, U, 3) m, rows of constant ζ, and their r (M,).

    Rows run from the bottom (ζ = -1, or the plane z = ``z_min`` m when it cuts the
    obstacle) to the top pole; columns are azimuths u in [0, 2π] (the first column is
    repeated at the end, so that the grid closes for drawing). Rows with r = 0 are poles.
    Returns an empty (0, U, 3) grid when the obstacle lies wholly below ``z_min``.
    """
    row = obstacle.row()
    c, z0 = obstacle.axes[2], obstacle.center[2]
    zeta_min = -1.0 if z_min is None else max(-1.0, (float(z_min) - z0) / c)
    if zeta_min >= 1.0:
        return np.zeros((0, azimuths + 1, 3)), np.zeros(0)
    u = np.linspace(0.0, 2.0 * math.pi, azimuths + 1)
    rows, radii = [], []
    for chart, t, _zeta, r in _meridian(obstacle, meridians, zeta_min):
        q = reference.surface_point(row, u, np.full_like(u, t), chart)
        q[-1] = q[0]
        rows.append(q)
        radii.append(r)
    return np.stack(rows), np.asarray(radii)


def obstacle_mesh(
    obstacle: Obstacle, *, azimuths: int = 48, meridians: int = 48, z_min: float | None = None
) -> trimesh.Trimesh:
    """A closed triangle mesh (m) of an obstacle's surface, cut at z = ``z_min`` with a flat floor."""
    grid, radii = surface_grid(obstacle, azimuths=azimuths, meridians=meridians, z_min=z_min)
    if not len(grid):
        return trimesh.Trimesh()
    nu = azimuths
    verts: list[np.ndarray] = []
    faces: list[list[int]] = []
    rings: list[tuple[int, int]] = []  # (first vertex, count) per row; count 1 is a pole
    base = 0
    for q, r in zip(grid, radii):
        if r <= POLE_EPS:
            verts.append(q[:1])
            rings.append((base, 1))
            base += 1
        else:
            verts.append(q[:nu])
            rings.append((base, nu))
            base += nu
    if rings[0][1] > 1:  # a cut floor: close it with a fan about the axis
        centre = np.array([[*obstacle.center[:2], grid[0, 0, 2]]])
        verts.append(centre)
        rings.insert(0, (base, 1))
        base += 1
    if rings[-1][1] > 1:  # a top without a pole (cannot happen for a closed profile; be safe)
        centre = np.array([[*obstacle.center[:2], grid[-1, 0, 2]]])
        verts.append(centre)
        rings.append((base, 1))
        base += 1
    for (s0, n0), (s1, n1) in zip(rings[:-1], rings[1:]):
        if n0 == 1 and n1 == 1:
            continue
        for j in range(nu):
            jn = (j + 1) % nu
            # rows run upward and u counter-clockwise: (Δu × Δz) points outward
            if n0 == 1:
                faces.append([s0, s1 + jn, s1 + j])
            elif n1 == 1:
                faces.append([s0 + j, s0 + jn, s1])
            else:
                faces.append([s0 + j, s0 + jn, s1 + j])
                faces.append([s0 + jn, s1 + jn, s1 + j])
    return trimesh.Trimesh(np.concatenate(verts), np.asarray(faces, dtype=np.int64), process=True)


# --------------------------------------------------------------------------- paths


def as_paths(paths) -> list[Path]:
    """A list of :class:`Path` from a Path, a TraceResult or a sequence of Paths."""
    if isinstance(paths, Path):
        return [paths]
    if isinstance(paths, TraceResult):
        return paths.paths()
    out = list(paths)
    for i, p in enumerate(out):
        if not isinstance(p, Path):
            raise TypeError(f"paths[{i}] must be an afm.Path, got {type(p).__name__}")
    return out


def _labels(paths: Sequence[Path], labels) -> list[str]:
    if labels is None:
        return [f"path {i}" for i in range(len(paths))]
    labels = [str(x) for x in labels]
    if len(labels) != len(paths):
        raise ValueError(f"expected {len(paths)} labels, one per path, but got {len(labels)}")
    return labels


def path_tube(points, radius: float = 0.15, *, sections: int = 8) -> trimesh.Trimesh:
    """A closed tube mesh of ``radius`` (m) along the polyline ``points`` (n, 3) m."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    p = p[np.isfinite(p).all(axis=1)]
    if len(p):
        keep = np.concatenate([[True], np.linalg.norm(np.diff(p, axis=0), axis=1) > 1e-9])
        p = p[keep]
    if len(p) < 2:
        return trimesh.creation.icosphere(subdivisions=1, radius=radius).apply_translation(p[0]) if len(p) else trimesh.Trimesh()
    seg = np.diff(p, axis=0)
    seg /= np.linalg.norm(seg, axis=1, keepdims=True)
    tan = np.empty_like(p)
    tan[0], tan[-1] = seg[0], seg[-1]
    mid = seg[:-1] + seg[1:]
    norm = np.linalg.norm(mid, axis=1, keepdims=True)
    tan[1:-1] = np.where(norm > 1e-9, mid / np.maximum(norm, 1e-12), seg[1:])
    helper = np.array([0.0, 0.0, 1.0]) if abs(tan[0, 2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    n = np.cross(tan[0], helper)
    n /= np.linalg.norm(n)
    phi = np.linspace(0.0, 2.0 * math.pi, sections, endpoint=False)
    rings = []
    for i in range(len(p)):  # parallel transport of the normal along the curve
        n = n - np.dot(n, tan[i]) * tan[i]
        n /= np.linalg.norm(n)
        b = np.cross(tan[i], n)
        rings.append(p[i] + radius * (np.cos(phi)[:, None] * n + np.sin(phi)[:, None] * b))
    verts = np.concatenate(rings + [p[:1], p[-1:]])
    m, k = len(p), sections
    faces = []
    for i in range(m - 1):
        for j in range(k):
            a0, a1 = i * k + j, i * k + (j + 1) % k
            b0, b1 = a0 + k, a1 + k
            faces += [[a0, b1, b0], [a0, a1, b1]]  # outward: ring runs counter-clockwise about the tangent
    c0, c1 = m * k, m * k + 1
    for j in range(k):
        faces.append([c0, (j + 1) % k, j])
        faces.append([c1, (m - 1) * k + j, (m - 1) * k + (j + 1) % k])
    return trimesh.Trimesh(verts, np.asarray(faces), process=True)


def _rgba(i: int):
    return PATH_RGBA[i % len(PATH_RGBA)]


def scene_meshes(
    scene: Scene,
    paths=(),
    *,
    labels=None,
    tube_radius: float = 0.15,
    resolution: int = 48,
    lines: bool = True,
    clip_ground: bool = True,
) -> trimesh.Scene:
    """The scene as a :class:`trimesh.Scene`: one mesh per obstacle, a tube (and a line) per path.

    Node names: ``obstacle_<name>``, ``path_<i>_tube``, ``path_<i>_line``. Obstacles are cut
    at the floor of the scene's bounds when ``clip_ground`` (the paper's obstacles stand
    on the ground, z0 = 0). ``resolution``: azimuths and meridian samples per obstacle.
    """
    if not (isinstance(tube_radius, (int, float)) and tube_radius > 0 and math.isfinite(tube_radius)):
        raise ValueError(f"tube_radius must be a positive number (m), got {tube_radius!r}")
    if not (isinstance(resolution, int) and resolution >= 4):
        raise ValueError(f"resolution must be an integer >= 4, got {resolution!r}")
    require_memory(len(scene.obstacles) * resolution**2 * MESH_BYTES, "cpu",
                   f"resolution={resolution} gives {len(scene.obstacles)} obstacle meshes of {resolution**2} "
                   "vertices: they need", "a smaller resolution")
    ps = as_paths(paths)
    names = _labels(ps, labels)
    z_min = scene.bounds[0][2] if clip_ground else None
    out = trimesh.Scene()
    for i, ob in enumerate(scene.obstacles):
        mesh = obstacle_mesh(ob, azimuths=resolution, meridians=resolution, z_min=z_min)
        if mesh.is_empty:
            continue
        mesh.visual.vertex_colors = OBSTACLE_RGBA
        name = f"obstacle_{ob.name or i + 1}"
        out.add_geometry(mesh, node_name=name, geom_name=name)
    for j, m in enumerate(getattr(scene, "meshes", ())):  # triangle-mesh obstacles (afm/mesh.py), as they are
        mesh = trimesh.Trimesh(np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces), process=False)
        mesh.visual.vertex_colors = OBSTACLE_RGBA
        name = f"mesh_{m.name or j + 1}"
        out.add_geometry(mesh, node_name=name, geom_name=name)
    for i, p in enumerate(ps):
        tube = path_tube(p.points, tube_radius)
        tube.visual.vertex_colors = _rgba(i)
        tube.metadata["label"] = names[i]
        out.add_geometry(tube, node_name=f"path_{i}_tube", geom_name=f"path_{i}_tube")
        if lines and len(p.points) >= 2:
            line = trimesh.load_path(np.asarray(p.points, dtype=np.float64))
            line.colors = np.tile(np.asarray(_rgba(i), dtype=np.uint8), (len(line.entities), 1))
            out.add_geometry(line, node_name=f"path_{i}_line", geom_name=f"path_{i}_line")
    out.metadata["units"] = "m"
    return out


def write_glb(scene: Scene, paths=(), file: str | os.PathLike = "scene.glb", **options) -> str:
    """Write the scene, its obstacles and the paths (tubes and lines) as binary glTF (.glb)."""
    data = scene_meshes(scene, paths, **options).export(file_type="glb")
    with open(file, "wb") as fh:
        fh.write(data)
    return os.fspath(file)


def write_ply(scene: Scene, paths=(), file: str | os.PathLike = "scene.ply", **options) -> str:
    """Write obstacles and path tubes as one combined triangle mesh with vertex colours (.ply)."""
    options["lines"] = False
    sc = scene_meshes(scene, paths, **options)
    meshes = [g for g in sc.dump() if isinstance(g, trimesh.Trimesh)]
    mesh = trimesh.util.concatenate(meshes) if meshes else trimesh.Trimesh()
    data = mesh.export(file_type="ply")
    with open(file, "wb") as fh:
        fh.write(data)
    return os.fspath(file)


# --------------------------------------------------------------------------- waypoints


def jsonable(value):
    """``value`` with NumPy scalars and arrays turned into plain Python, inf/NaN into None."""
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        v = float(value)
        return v if math.isfinite(v) else None
    if isinstance(value, (np.bool_,)):
        return bool(value)
    return value


def in_degrees(values: dict) -> dict:
    """values with the planner's angle ``theta`` (rad; a number or a list) as ``theta_deg`` (deg)."""
    out = dict(values)
    if "theta" in out:
        v = out.pop("theta")
        out["theta_deg"] = [math.degrees(x) for x in v] if isinstance(v, (list, tuple)) else math.degrees(v)
    return out


def path_record(path: Path, index: int = 0, label: str | None = None) -> dict:
    """One path's status and metrics as plain data (lengths m, times s, angles deg)."""
    return jsonable(
        {
            "path": index,
            "label": label if label is not None else f"path {index}",
            "status": path.status.name,
            "status_code": int(path.status),
            "message": path.message,
            "points": int(len(path.points)),
            "length_m": path.length,
            "iterations": path.iterations,
            "min_clearance_m": path.min_clearance,
            "highest_m": path.highest,
            "max_turn_deg": math.degrees(path.max_turn),
            "flight_time_s": path.flight_time,
            "start_m": path.points[0] if len(path.points) else None,
            "end_m": path.points[-1] if len(path.points) else None,
            "nonconverged": path.nonconverged,
            "projected": path.projected,
            "params": in_degrees(path.params),
        }
    )


def write_paths_csv(paths, file: str | os.PathLike, *, labels=None) -> str:
    """Waypoints of every path: columns path, index, t_s, x_m, y_m, z_m (one row per point)."""
    ps = as_paths(paths)
    with open(file, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(CSV_COLUMNS)
        for i, p in enumerate(ps):
            for k, (t, q) in enumerate(zip(p.times, p.points)):
                w.writerow([i, k, f"{t:.9g}", f"{q[0]:.9g}", f"{q[1]:.9g}", f"{q[2]:.9g}"])
    return os.fspath(file)


def write_paths_json(paths, file: str | os.PathLike, *, labels=None, scene: Scene | None = None, extra=None) -> str:
    """The companion of the CSV: per path its label, status, message and metrics; the scene's name."""
    ps = as_paths(paths)
    names = _labels(ps, labels)
    doc = {
        "units": {"length": "m", "time": "s", "angle": "deg"},
        "csv_columns": list(CSV_COLUMNS),
        "paths": [path_record(p, i, names[i]) for i, p in enumerate(ps)],
    }
    if scene is not None:
        doc["scene"] = {"name": scene.name, "source": scene.source, "start_m": scene.start, "goal_m": scene.goal,
                        "obstacles": len(scene.obstacles)}
    if extra:
        doc.update(extra)
    with open(file, "w", encoding="utf-8") as fh:
        json.dump(jsonable(doc), fh, indent=1)
    return os.fspath(file)


def write_paths_npz(paths, file: str | os.PathLike, *, labels=None, **arrays) -> str:
    """Paths as padded arrays: points (P, n, 3) m and times (P, n) s (NaN-padded), count, status, label."""
    ps = as_paths(paths)
    names = _labels(ps, labels)
    n = max((len(p.points) for p in ps), default=0)
    pts = np.full((len(ps), n, 3), np.nan)
    times = np.full((len(ps), n), np.nan)
    for i, p in enumerate(ps):
        pts[i, : len(p.points)] = p.points
        times[i, : len(p.times)] = p.times
    np.savez_compressed(
        file,
        points_m=pts,
        times_s=times,
        count=np.array([len(p.points) for p in ps], dtype=np.int64),
        status=np.array([int(p.status) for p in ps], dtype=np.int64),
        length_m=np.array([p.length for p in ps]),
        label=np.array(names, dtype=str),
        **arrays,
    )
    return os.fspath(file)
