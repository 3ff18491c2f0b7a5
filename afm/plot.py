"""Figures of scenes, paths, streamline fields, λ sweeps and thrust fits (matplotlib, headless).

Every function takes result objects (:class:`afm.Scene`, :class:`afm.Path`,
:class:`afm.TraceResult`, :class:`afm.thrust.ThrustFit`), builds a
:class:`matplotlib.figure.Figure` on the Agg canvas (no pyplot, no window, no global
state), labels every axis with its unit, and returns the Figure. With ``file=`` (a path
stem; a ``.png`` or ``.svg`` suffix is dropped) it also writes ``<stem>.png`` and
``<stem>.svg``; the paths written are in ``fig.afm_files``.

- :func:`plot_scene`    the 3-D scene, obstacles true to shape, and paths (paper Figs. 1, 3, 4)
- :func:`plot_heights`  height z against path length (Figs. 2, 5)
- :func:`plot_thrust`   continuous demand F*(t) and the fitted constant levels per axis (Fig. 6)
- :func:`plot_field`    streamlines from a seed grid over a plane, coloured by speed, and a
                        slice map of |v_d − v_T| on that plane (:func:`field_slice`)
- :func:`plot_sweep`    a λ0 sweep: paths and height curves, one colour per λ0

Colours follow the paper where it has them: the improved method ("afm") red, the
original IFDS ("ifds") blue.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from matplotlib import colormaps
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection
from matplotlib.colors import Normalize
from matplotlib.figure import Figure
from mpl_toolkits.mplot3d import Axes3D  # noqa: F401  (registers the "3d" projection)

from . import reference
from .export import as_paths, surface_grid
from .paths import Path, Status, TraceResult
from .scene import Scene

__all__ = [
    "save",
    "draw_obstacles",
    "plot_scene",
    "plot_heights",
    "plot_thrust",
    "FieldSlice",
    "field_slice",
    "plot_field",
    "plot_sweep",
    "formulation_color",
    "arc_length",
]

FORMULATION_COLORS = {"afm": "tab:red", "ifds": "tab:blue"}  # the paper's red (improved), blue (original)
FORMULATION_NAMES = {"afm": "afm (improved)", "ifds": "ifds (original)"}
OBSTACLE_COLOR = "0.62"  # obstacle surfaces: mid grey
OBSTACLE_ALPHA = 0.35  # translucent, so paths behind obstacles stay visible
DPI = 150  # PNG resolution
RASTER_SEGMENTS = 20_000  # streamline fields with more segments draw them as an image in the SVG
PLANE_AXES = {"x": (1, 2), "y": (0, 2), "z": (0, 1)}  # in-plane axes (horizontal, vertical) per normal


def _figure(width: float, height: float) -> Figure:
    fig = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def save(fig: Figure, file: str | os.PathLike) -> list[str]:
    """Write ``fig`` as ``<stem>.png`` and ``<stem>.svg``; return the two paths."""
    stem = os.fspath(file)
    root, ext = os.path.splitext(stem)
    if ext.lower() in (".png", ".svg"):
        stem = root
    folder = os.path.dirname(stem)
    if folder:
        os.makedirs(folder, exist_ok=True)
    out = []
    for ext in (".png", ".svg"):
        fig.savefig(stem + ext, dpi=DPI)
        out.append(stem + ext)
    fig.afm_files = out
    return out


def _finish(fig: Figure, file) -> Figure:
    fig.afm_files = save(fig, file) if file is not None else []
    return fig


def formulation_color(formulation: str | None, index: int = 0) -> str:
    """The paper's colour of a formulation, else the tab10 colour ``index``."""
    if formulation in FORMULATION_COLORS:
        return FORMULATION_COLORS[formulation]
    return f"C{index % 10}"


def arc_length(points) -> np.ndarray:
    """Cumulative length (m) along a polyline (n, 3), starting at 0."""
    p = np.asarray(points, dtype=np.float64)
    if len(p) == 0:
        return np.zeros(0)
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])


def _labels_colors(paths: Sequence[Path], labels, colors):
    n = len(paths)
    if labels is None:
        labels = []
        for i, p in enumerate(paths):
            f = p.params.get("formulation") if p.params else None
            labels.append(FORMULATION_NAMES.get(f, f"path {i + 1}"))
    labels = [str(x) for x in labels]
    if len(labels) != n:
        raise ValueError(f"expected {n} labels, one per path, but got {len(labels)}")
    labels = [lab if p.status == Status.reached else f"{lab} ({p.status.name})" for lab, p in zip(labels, paths)]
    if colors is None:
        colors = [formulation_color(p.params.get("formulation") if p.params else None, i) for i, p in enumerate(paths)]
        if len(set(colors)) < n:
            colors = [f"C{i % 10}" for i in range(n)]
    colors = list(colors)
    if len(colors) != n:
        raise ValueError(f"expected {n} colors, one per path, but got {len(colors)}")
    return labels, colors


# --------------------------------------------------------------------------- 3-D scene


def _view_box(scene: Scene, paths: Sequence[Path], clip_ground: bool):
    """Axis limits (lo, hi) (m) holding the obstacles, start, goal and paths, inside the bounds."""
    pts = [np.asarray(scene.start), np.asarray(scene.goal)]
    for ob in scene.obstacles:
        r = np.array([ob.axes[0], ob.axes[1], 0.0]) * (1.0 + max(ob.taper, 0.0)) + np.array([0, 0, ob.axes[2]])
        pts += [np.asarray(ob.center) - r, np.asarray(ob.center) + r]
    for m in getattr(scene, "meshes", ()):
        v = np.asarray(m.vertices, dtype=np.float64)
        pts += [v.min(axis=0), v.max(axis=0)]
    for p in paths:
        if len(p.points):
            pts += [p.points.min(axis=0), p.points.max(axis=0)]
    pts = np.array(pts)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    pad = 0.04 * (hi - lo).max()
    lo, hi = lo - pad, hi + pad
    blo, bhi = np.asarray(scene.bounds[0]), np.asarray(scene.bounds[1])
    lo, hi = np.maximum(lo, blo), np.minimum(hi, bhi)
    if clip_ground:
        lo[2] = max(lo[2], blo[2])
    return lo, hi


def draw_obstacles(ax, scene: Scene, *, resolution: int = 40, clip_ground: bool = True, numbers: bool = True) -> list:
    """Draw each obstacle's true surface on a 3-D axes (both charts, cut at the bounds' floor).

    Returns the surface artists (one per obstacle drawn).
    """
    z_min = scene.bounds[0][2] if clip_ground else None
    out = []
    for i, ob in enumerate(scene.obstacles):
        grid, _ = surface_grid(ob, azimuths=resolution, meridians=resolution, z_min=z_min)
        if not len(grid):
            continue
        surf = ax.plot_surface(
            grid[..., 0], grid[..., 1], grid[..., 2],
            color=OBSTACLE_COLOR, alpha=OBSTACLE_ALPHA, linewidth=0.0, antialiased=True, shade=True,
            rstride=1, cstride=1, rasterized=True,  # keeps the SVG small; paths and axes stay vector
        )
        out.append(surf)
        if numbers:
            top = grid[-1, 0]
            ax.text(top[0], top[1], top[2] + 0.4, ob.name or str(i + 1), fontsize=7, ha="center", color="0.2")
    for m in getattr(scene, "meshes", ()):  # triangle-mesh obstacles (afm/mesh.py), drawn as they are
        from mpl_toolkits.mplot3d.art3d import Poly3DCollection

        tri = np.asarray(m.vertices, dtype=np.float64)[np.asarray(m.faces)]
        poly = Poly3DCollection(tri, facecolor=OBSTACLE_COLOR, alpha=OBSTACLE_ALPHA, linewidths=0.0, rasterized=True)
        out.append(ax.add_collection3d(poly) or poly)
    return out


def _scene_axes(ax, scene: Scene, paths: Sequence[Path], labels, colors, *, resolution: int, clip_ground: bool,
                elev: float, azim: float, linestyles=None):
    draw_obstacles(ax, scene, resolution=resolution, clip_ground=clip_ground)
    for i, (p, lab, col) in enumerate(zip(paths, labels, colors)):
        ls = linestyles[i] if linestyles else "-"
        ax.plot(p.points[:, 0], p.points[:, 1], p.points[:, 2], color=col, lw=1.8, ls=ls, label=lab)
    s, g = scene.start, scene.goal
    ax.scatter([s[0]], [s[1]], [s[2]], color="k", marker="o", s=22, label="start", depthshade=False)
    ax.scatter([g[0]], [g[1]], [g[2]], color="k", marker="*", s=70, label="goal", depthshade=False)
    lo, hi = _view_box(scene, paths, clip_ground)
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_zlim(lo[2], hi[2])
    span = hi - lo
    ax.set_box_aspect((span[0], span[1], max(span[2], 0.3 * max(span[0], span[1]))), zoom=0.95)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.zaxis.set_rotate_label(False)  # keep "z (m)" upright whatever the view
    ax.set_zlabel("z (m)", rotation=90)
    ax.view_init(elev=elev, azim=azim)
    ax.legend(loc="upper left", fontsize=8, framealpha=0.85)


def plot_scene(
    scene: Scene,
    paths=(),
    labels: Sequence[str] | None = None,
    colors: Sequence | None = None,
    *,
    title: str | None = None,
    resolution: int = 40,
    clip_ground: bool = True,
    elev: float = 28.0,
    azim: float = -125.0,
    file: str | os.PathLike | None = None,
) -> Figure:
    """The 3-D scene: obstacles true to shape (grey), start (●), goal (★) and paths (legend).

    paths: a Path, a TraceResult or a sequence of Paths; labels default to the paths'
    formulation ("afm (improved)", "ifds (original)") or "path i"; colours to the paper's
    red (afm) and blue (ifds). ``resolution``: azimuth and meridian samples per obstacle.
    elev, azim: the view (deg). The floor of the bounds cuts the obstacles when ``clip_ground``.
    """
    ps = as_paths(paths)
    labels, colors = _labels_colors(ps, labels, colors)
    fig = _figure(7.0, 5.6)
    ax = fig.add_subplot(projection="3d")
    _scene_axes(ax, scene, ps, labels, colors, resolution=resolution, clip_ground=clip_ground, elev=elev, azim=azim)
    count = len(scene.obstacles) + len(getattr(scene, "meshes", ()))
    ax.set_title(title or f"{scene.name or 'scene'}: {count} obstacles")
    return _finish(fig, file)


# --------------------------------------------------------------------------- height curves


def _height_axes(ax, paths: Sequence[Path], labels, colors, linestyles=None, mark_highest: bool = True):
    for i, (p, lab, col) in enumerate(zip(paths, labels, colors)):
        s = arc_length(p.points)
        ls = linestyles[i] if linestyles else "-"
        ax.plot(s, p.points[:, 2], color=col, lw=1.6, ls=ls, label=lab)
        if mark_highest and len(p.points):
            k = int(np.argmax(p.points[:, 2]))
            ax.plot([s[k]], [p.points[k, 2]], marker="^", color=col, ms=5, ls="none")
    ax.set_xlabel("path length s (m)")
    ax.set_ylabel("height z (m)")
    ax.grid(True, alpha=0.3)
    if paths:
        ax.legend(fontsize=8, loc="best")


def plot_heights(
    paths,
    labels: Sequence[str] | None = None,
    colors: Sequence | None = None,
    *,
    title: str | None = None,
    file: str | os.PathLike | None = None,
) -> Figure:
    """Flying height z (m) against the length flown along each path (m); ▲ marks the highest point."""
    ps = as_paths(paths)
    labels, colors = _labels_colors(ps, labels, colors)
    fig = _figure(6.4, 3.8)
    ax = fig.add_subplot()
    _height_axes(ax, ps, labels, colors)
    ax.set_title(title or "height curves")
    return _finish(fig, file)


# --------------------------------------------------------------------------- thrust fit


def plot_thrust(fit, path: int = 0, *, title: str | None = None, file: str | os.PathLike | None = None) -> Figure:
    """The constant-thrust fit of one path (paper Fig. 6): per axis the continuous demand
    F*(t) (N), its mean over each switching interval J/ΔT (N) and the fitted constant
    levels L·F̂/N (N); a fourth panel shows the accumulated impulse error (N·s) per axis
    with the threshold ±γ."""
    from .thrust import AXES

    d = fit.demand
    prm = fit.params
    n = int(d.sample_count[path])
    m = int(d.interval_count[path])
    t = d.times_s[path, :n]
    edges = np.arange(m + 1) * prm.interval_s
    fig = _figure(7.2, 8.0)
    axes = fig.subplots(4, 1, sharex=True)
    for a in range(3):
        ax = axes[a]
        ax.plot(t, d.force_N[path, :n, a], color="0.25", lw=1.2, label="continuous demand F*(t)")
        mean = d.impulse_Ns[path, :m, a] / prm.interval_s
        fitted = fit.thrust_N[path, :m, a]
        if m:
            ax.plot(edges, np.append(mean, mean[-1]), drawstyle="steps-post", color="tab:blue", lw=0.9, ls=":",
                    label="interval mean J/ΔT")
            ax.plot(edges, np.append(fitted, fitted[-1]), drawstyle="steps-post", color="tab:red", lw=1.4,
                    label=f"fitted constant thrust ({fit.strategy})")
        ax.axhline(0.0, color="0.6", lw=0.6)
        ax.set_ylabel(f"$F_{AXES[a]}$ (N)")
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize=7, loc="lower left", bbox_to_anchor=(0.0, 1.0), ncol=3, frameon=False)
    ax = axes[3]
    for a in range(3):
        ax.plot(edges[1:], fit.error_Ns[path, :m, a], drawstyle="steps-post", color=f"C{a}", lw=1.1,
                label=f"$\\Delta I_{AXES[a]}$")
    g = fit.threshold_Ns
    if math.isfinite(g) and g > 0:
        ax.axhline(g, color="0.4", lw=0.8, ls="--", label="±γ")
        ax.axhline(-g, color="0.4", lw=0.8, ls="--")
    ax.set_ylabel("impulse error (N·s)")
    ax.set_xlabel("t (s)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc="lower left", bbox_to_anchor=(0.0, 1.0), ncol=4, frameon=False)
    fig.suptitle(
        title
        or f"constant-thrust fit, path {path}: ΔT = {prm.interval_s:g} s, F̂ = {prm.thrust_max_N:g} N, "
        f"N = {prm.levels}, m = {prm.mass_kg:g} kg",
        fontsize=10,
    )
    return _finish(fig, file)


# --------------------------------------------------------------------------- streamline field


@dataclass(frozen=True)
class FieldSlice:
    """|v_d − v_T| (m/s) on a regular grid over a plane: the data of :func:`plot_field`'s map.

    plane: the normal axis ("x", "y" or "z"); offset (m): its coordinate; h, v (m): the
    grid's in-plane coordinates (1-D, horizontal and vertical axes of PLANE_AXES);
    deviation (nv, nh) m/s, NaN inside obstacles; speed (nv, nh) |v_d| m/s; inside (nv, nh) bool.
    """

    plane: str
    offset: float
    h: np.ndarray
    v: np.ndarray
    deviation: np.ndarray
    speed: np.ndarray
    inside: np.ndarray


def _plane_points(scene: Scene, plane: str, offset: float, shape) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    ih, iv = PLANE_AXES[plane]
    lo, hi = np.asarray(scene.bounds[0], float), np.asarray(scene.bounds[1], float)
    h = np.linspace(lo[ih], hi[ih], int(shape[0]))
    v = np.linspace(lo[iv], hi[iv], int(shape[1]))
    H, V = np.meshgrid(h, v)  # (nv, nh)
    pts = np.zeros(H.shape + (3,))
    pts[..., ih], pts[..., iv] = H, V
    pts[..., "xyz".index(plane)] = offset
    return h, v, pts


def _inside(scene: Scene, pts: np.ndarray) -> np.ndarray:
    flat = pts.reshape(-1, 3)
    inside = np.zeros(len(flat), bool)
    for ob in scene.obstacles:
        inside |= reference.gamma(flat, ob.row()) < 1.0
    return inside.reshape(pts.shape[:-1])


def field_slice(
    scene: Scene,
    *,
    plane: str = "z",
    offset: float | None = None,
    shape: tuple[int, int] = (120, 120),
    device: str | None = None,
    formulation: str | None = None,
) -> FieldSlice:
    """Evaluate v_d on a grid over a plane of the scene's bounds (one launch) and its
    deviation from the target flow v_T = C (goal − x)/|goal − x| (m/s).

    plane: the normal axis; offset (m): default the start's coordinate on it; shape: grid
    points along the plane's (horizontal, vertical) axes; formulation: "afm" or "ifds"
    (default the scene's).
    """
    from .field import Field

    if plane not in PLANE_AXES:
        raise ValueError(f"plane must be one of x, y, z; got {plane!r}")
    off = float(scene.start["xyz".index(plane)] if offset is None else offset)
    h, v, pts = _plane_points(scene, plane, off, shape)
    flat = pts.reshape(-1, 3)
    vd = Field(scene, device=device, formulation=formulation).evaluate(flat).velocity.astype(np.float64)
    to_goal = np.asarray(scene.goal) - flat
    dist = np.linalg.norm(to_goal, axis=1, keepdims=True)
    vt = scene.uav.speed * np.where(dist > 1e-6, to_goal / np.maximum(dist, 1e-12), 0.0)
    dev = np.linalg.norm(vd - vt, axis=1).reshape(pts.shape[:-1])
    inside = _inside(scene, pts)
    dev = np.where(inside, np.nan, dev)
    speed = np.where(inside, np.nan, np.linalg.norm(vd, axis=1).reshape(pts.shape[:-1]))
    return FieldSlice(plane, off, h, v, dev, speed, inside)


def _cross_sections(ax, scene: Scene, plane: str, offset: float, resolution: int = 300):
    """Outline every obstacle's cut by the plane (the contour Γ = 1), filled light grey."""
    h, v, pts = _plane_points(scene, plane, offset, (resolution, resolution))
    H, V = np.meshgrid(h, v)
    drawn = 0
    for ob in scene.obstacles:
        g = reference.gamma(pts.reshape(-1, 3), ob.row()).reshape(H.shape)
        if np.nanmin(g) >= 1.0:
            continue
        ax.contourf(H, V, g, levels=[0.0, 1.0], colors=["0.8"], alpha=0.9, zorder=2.2)
        ax.contour(H, V, g, levels=[1.0], colors=["0.15"], linewidths=0.9, zorder=2.3)
        drawn += 1
    return drawn


def plot_field(
    scene: Scene,
    seeds: np.ndarray,
    result: TraceResult,
    *,
    plane: str = "z",
    offset: float | None = None,
    slice: FieldSlice | None = None,
    title: str | None = None,
    file: str | os.PathLike | None = None,
) -> Figure:
    """A streamline field: left, the streamlines traced from a seed grid over a plane
    (``afm.streamline_field``), projected onto that plane and coloured by speed (m/s),
    with the obstacles' cross-sections at the plane; right (when ``slice`` is given),
    the map of |v_d − v_T| (m/s) on the plane. Above RASTER_SEGMENTS segments the
    streamlines are rasterized in the SVG (at DPI), which keeps it small."""
    if plane not in PLANE_AXES:
        raise ValueError(f"plane must be one of x, y, z; got {plane!r}")
    ih, iv = PLANE_AXES[plane]
    off = float(scene.start["xyz".index(plane)] if offset is None else offset)
    names = "xyz"
    lo, hi = scene.bounds
    ratio = (hi[iv] - lo[iv]) / (hi[ih] - lo[ih])  # panel height over width (equal aspect)
    panel = 5.4
    height = min(max((panel - 1.3) * ratio + 1.5, 3.0), 7.5)  # the colour bar takes ~1.3 in of width
    fig = _figure(2 * panel + 1.6 if slice is not None else panel + 0.9, height)
    axes = fig.subplots(1, 2 if slice is not None else 1, squeeze=False)[0]
    ax = axes[0]
    segs, speeds = [], []
    for i in range(len(result)):
        n = int(result.count[i])
        if n < 2:
            continue
        p = result.points[i, :n][:, [ih, iv]].astype(np.float64)
        t = result.times[i, :n].astype(np.float64)
        d3 = np.linalg.norm(np.diff(result.points[i, :n].astype(np.float64), axis=0), axis=1)
        dt = np.diff(t)
        sp = np.where(dt > 0, d3 / np.where(dt > 0, dt, 1.0), np.nan)
        segs.append(np.stack([p[:-1], p[1:]], axis=1))
        speeds.append(sp)
    _cross_sections(ax, scene, plane, off)
    if segs:
        segs = np.concatenate(segs)
        speeds = np.concatenate(speeds)
        finite = np.isfinite(speeds)
        vmax = float(np.nanmax(speeds)) if finite.any() else 1.0
        # one SVG element per segment: 10⁴ streamlines would write ~50 MB; above RASTER_SEGMENTS
        # the streamlines are an image at DPI there (axes, text and cross-sections stay vector)
        lc = LineCollection(segs[finite], array=speeds[finite], cmap="viridis", norm=Normalize(0.0, vmax),
                            linewidths=0.7, rasterized=bool(finite.sum() > RASTER_SEGMENTS))
        ax.add_collection(lc)
        fig.colorbar(lc, ax=ax, label="speed |v| (m/s)", shrink=0.8)
    ax.plot(seeds[:, ih], seeds[:, iv], ls="none", marker=".", ms=2.0, color="0.35", label="seeds", zorder=0.5)
    ax.plot([scene.start[ih]], [scene.start[iv]], "ko", ms=5, label="start")
    ax.plot([scene.goal[ih]], [scene.goal[iv]], "k*", ms=10, label="goal")
    counts = {k: v for k, v in result.status_counts().items() if v}
    ax.set_title(title or f"streamlines from {len(result)} seeds on {plane} = {off:g} m\n"
                 + ", ".join(f"{k} {v}" for k, v in counts.items()), fontsize=9)
    for a in axes:
        a.set_xlim(lo[ih], hi[ih])
        a.set_ylim(lo[iv], hi[iv])
        a.set_aspect("equal")
        a.set_xlabel(f"{names[ih]} (m)")
        a.set_ylabel(f"{names[iv]} (m)")
    ax.legend(fontsize=7, loc="upper left", framealpha=0.85)
    if slice is not None:
        ax2 = axes[1]
        im = ax2.pcolormesh(slice.h, slice.v, slice.deviation, cmap="magma", shading="auto", rasterized=True)
        fig.colorbar(im, ax=ax2, label="$|v_d - v_T|$ (m/s)", shrink=0.8)
        _cross_sections(ax2, scene, plane, slice.offset)
        ax2.plot([scene.goal[ih]], [scene.goal[iv]], "w*", ms=10)
        ax2.set_title(f"disturbance $|v_d - v_T|$ on {plane} = {slice.offset:g} m", fontsize=9)
    return _finish(fig, file)


# --------------------------------------------------------------------------- λ sweep


def _fmt(v) -> str:
    return f"{v:g}" if isinstance(v, (int, float, np.floating)) and not isinstance(v, bool) else str(v)


KEY_NAMES = {"lambda0": "λ0", "rho0": "ρ0", "sigma0": "σ0", "theta": "θ (rad)", "safety_radius": "D0 (m)",
             "formulation": "", "integrator": "", "step": "Δt (s)"}


def sweep_labels(result: TraceResult, key: str = "lambda0") -> list[str]:
    """One legend label per path of a sweep: ``λ0 = 0.05 · ifds`` etc. (the swept values)."""
    out = []
    for i, prm in enumerate(result.params or [{}] * len(result)):
        parts = []
        keys = [key] + [k for k in prm if k not in (key, "seed")]
        for k in keys:
            if k not in prm:
                continue
            name = KEY_NAMES.get(k, k)
            parts.append(f"{name} = {_fmt(prm[k])}" if name else _fmt(prm[k]))
        if "seed" in prm and len({p.get("seed") for p in result.params}) > 1:
            parts.append(f"seed {prm['seed']}")
        out.append(" · ".join(parts) or f"path {i + 1}")
    return out


def plot_sweep(
    scene: Scene,
    result: TraceResult,
    *,
    key: str = "lambda0",
    title: str | None = None,
    resolution: int = 32,
    file: str | os.PathLike | None = None,
) -> Figure:
    """A parameter sweep (``afm.sweep``): left the 3-D paths, right their height curves.
    One colour per value of ``key`` (default λ0, paper Figs. 4 and 5); line styles tell
    formulations apart (solid afm, dashed ifds); failed paths are drawn thin."""
    ps = result.paths()
    params = list(result.params) if result.params else [{} for _ in ps]
    values = []
    for prm in params:
        if prm.get(key) not in values:
            values.append(prm.get(key))
    cmap = colormaps["plasma"]
    colors = []
    for i, prm in enumerate(params):
        if key in prm and len(values) > 1:
            colors.append(cmap(0.85 * values.index(prm[key]) / (len(values) - 1)))
        else:
            colors.append(f"C{i % 10}")
    styles = ["--" if prm.get("formulation") == "ifds" else "-" for prm in params]
    labels = sweep_labels(result, key)
    labels = [lab if p.status == Status.reached else f"{lab} ({p.status.name})" for lab, p in zip(labels, ps)]
    fig = _figure(13.0, 5.6)
    ax3 = fig.add_subplot(1, 2, 1, projection="3d")
    _scene_axes(ax3, scene, ps, labels, colors, resolution=resolution, clip_ground=True, elev=28.0, azim=-125.0,
                linestyles=styles)
    ax3.legend(loc="upper left", fontsize=7, framealpha=0.85)
    ax2 = fig.add_subplot(1, 2, 2)
    _height_axes(ax2, ps, labels, colors, linestyles=styles)
    name = KEY_NAMES.get(key, key) or key
    ax3.set_title(title or f"{scene.name or 'scene'}: {len(ps)} paths, one colour per {name}", fontsize=10)
    ax2.set_title("height curves", fontsize=10)
    return _finish(fig, file)


__all__ += ["sweep_labels"]
