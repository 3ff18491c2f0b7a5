"""The ``afm`` command line: plan, streamline field, sweep, thrust fit and export of a scene.

    afm plan scenes/table1.toml --compare              # afm and ifds paths, Figs. 1-2
    afm field scenes/table1.toml --grid 40x40          # streamlines over z = start's z
    afm sweep scenes/table1.toml --lambda0 0.5,0.2,0.05,0 --formulation afm,ifds
    afm thrust scenes/table1.toml --levels 20 --interval 0.5
    afm export scenes/table1.toml --compare            # GLB, PLY, CSV, JSON

Every subcommand takes a scene file and ``--device``, ``--formulation``, ``-o/--out``;
writes CSV/JSON/NPZ and PNG+SVG figures into the output folder; prints a summary table.
A user mistake (bad file, scene, option value or device) ends with one line
``afm: error: ...`` on stderr and exit status 2. docs/cli.md has the details.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import math
import os
import re
import sys
import time

import numpy as np

__all__ = ["main", "build_parser", "CLIError", "Progress"]

PROG = "afm"
DEFAULT_OUT = "out"
DEFAULT_SWEEP_LAMBDA0 = (0.5, 0.2, 0.05, 0.0)  # λ0 values swept when no list is given
BAR_WIDTH = 24  # characters of the progress bar


DEFAULT_THRESHOLD_NS = 0.1  # afm thrust's γ (N·s) where --threshold is not given


class CLIError(Exception):
    """A user mistake: reported as one line ``afm: error: ...``, exit status 2."""


class _Parser(argparse.ArgumentParser):
    """argparse, but errors raise :class:`CLIError` (one line, no usage dump)."""

    def error(self, message):  # noqa: D401
        sub = self.prog.split(" ", 1)[1] if " " in self.prog else ""
        raise CLIError(f"{sub}: {message}" if sub else message)


# --------------------------------------------------------------------------- option types


def _number(text: str, unit: str, *, low: float | None = None, strict: bool = False, high: float | None = None) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number ({unit}), got {text!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"expected a finite number ({unit}), got {text!r}")
    if low is not None and (v <= low if strict else v < low):
        what = "positive" if (strict and low == 0) else ("non-negative" if low == 0 else f">= {low:g}")
        raise argparse.ArgumentTypeError(f"expected a {what} number ({unit}), got {text!r}")
    if high is not None and v > high:
        raise argparse.ArgumentTypeError(f"expected a number <= {high:g} ({unit}), got {text!r}")
    return v


def _real(unit: str, low: float | None = None, strict: bool = False, high: float | None = None):
    def parse(text):
        return _number(text, unit, low=low, strict=strict, high=high)

    parse.__name__ = "number"
    return parse


def _integer(low: int = 1):
    def parse(text):
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer >= {low}, got {text!r}") from None
        if v < low:
            raise argparse.ArgumentTypeError(f"expected an integer >= {low}, got {text!r}")
        return v

    parse.__name__ = "integer"
    return parse


def _listof(item, choices=None):
    """A comma-separated list of ``item`` values (or of ``choices``)."""

    def parse(text):
        parts = [p.strip() for p in text.split(",")]
        if not parts or any(p == "" for p in parts):
            raise argparse.ArgumentTypeError(f"expected a comma-separated list without empty items, got {text!r}")
        if choices is not None:
            bad = [p for p in parts if p not in choices]
            if bad:
                raise argparse.ArgumentTypeError(f"invalid choice {bad[0]!r} in {text!r} (choose from {', '.join(choices)})")
            return parts
        return [item(p) for p in parts]

    parse.__name__ = "list"
    return parse


def _grid(text: str) -> tuple[int, int]:
    m = re.fullmatch(r"\s*(\d+)\s*[xX×,]\s*(\d+)\s*", text)
    if not m or int(m.group(1)) < 1 or int(m.group(2)) < 1:
        raise argparse.ArgumentTypeError(f"expected a grid NUxNV of positive integers such as 24x24, got {text!r}")
    return int(m.group(1)), int(m.group(2))


def _device(text: str) -> str:
    if not re.fullmatch(r"cpu|cuda(:\d+)?", text):
        raise argparse.ArgumentTypeError(f"expected cpu, cuda or cuda:N, got {text!r}")
    return text


# --------------------------------------------------------------------------- progress and output


class Progress:
    """A text progress bar on stderr, one tick per phase (a kernel launch, a figure, ...)."""

    def __init__(self, total: int, mode: str = "auto", stream=None):
        self.stream = stream or sys.stderr
        self.total = max(int(total), 1)
        self.done = 0
        self.t0 = time.perf_counter()
        isatty = getattr(self.stream, "isatty", lambda: False)()
        self.enabled = mode == "on" or (mode == "auto" and isatty)
        self.tty = isatty

    def _draw(self, label: str, final: bool = False) -> None:
        if not self.enabled:
            return
        k = min(self.done, self.total)
        fill = int(round(BAR_WIDTH * k / self.total))
        line = f"[{'#' * fill}{'.' * (BAR_WIDTH - fill)}] {k}/{self.total} {label} ({time.perf_counter() - self.t0:.1f} s)"
        if self.tty:
            self.stream.write("\r\x1b[2K" + line + ("\n" if final else ""))
        else:
            self.stream.write(line + "\n")
        self.stream.flush()

    def phase(self, label: str) -> None:
        """Announce the next phase (drawn as started; counted when the next one starts)."""
        self._draw(label)
        self.done += 1

    def finish(self) -> None:
        self.done = self.total
        self._draw("done", final=True)


def _table(rows: list[dict], columns: list[tuple[str, str, str]]) -> str:
    """Plain text table: columns are (key, heading, format)."""
    cells = [[h for _, h, _ in columns]]
    for r in rows:
        line = []
        for key, _, fmt in columns:
            v = r.get(key)
            if v is None or (isinstance(v, float) and math.isnan(v)):
                line.append("-")
            elif isinstance(v, float) and math.isinf(v):
                line.append("inf")
            else:
                line.append(fmt.format(v))
        cells.append(line)
    width = [max(len(c[i]) for c in cells) for i in range(len(columns))]
    out = []
    for n, line in enumerate(cells):
        out.append("  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(line, width))).rstrip())
        if n == 0:
            out.append("  ".join("-" * w for w in width))
    return "\n".join(out)


PATH_COLUMNS = [
    ("label", "path", "{}"),
    ("status", "status", "{}"),
    ("length", "length (m)", "{:.3f}"),
    ("iterations", "iterations", "{}"),
    ("clearance", "clearance (m)", "{:.3f}"),
    ("highest", "highest point (x, y, z) (m)", "{}"),
]


def _path_row(path, label: str) -> dict:
    h = path.highest
    return {
        "label": label,
        "status": path.status.name,
        "length": path.length,
        "iterations": path.iterations,
        "clearance": path.min_clearance,
        "highest": f"({h[0]:.2f}, {h[1]:.2f}, {h[2]:.2f})",
    }


def _print_paths(paths, labels, extra_columns=(), extra=None) -> None:
    rows = []
    for i, (p, lab) in enumerate(zip(paths, labels)):
        r = _path_row(p, lab)
        if extra:
            r.update(extra[i])
        rows.append(r)
    cols = PATH_COLUMNS[:1] + list(extra_columns) + PATH_COLUMNS[1:]
    print(_table(rows, cols))


def _print_files(files: list[str]) -> None:
    print("wrote " + ", ".join(files))


@contextlib.contextmanager
def _quiet_stderr_fd():
    """Silence file descriptor 2 (native code's messages, e.g. Warp's CUDA driver warning)."""
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError, AttributeError):
        yield
        return
    null = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(null, 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(null)


def _start_warp(args) -> str:
    """Initialise Warp quietly and return the checked device name (CLIError if absent)."""
    import warp as wp

    from . import device as _device_mod

    if not args.verbose:
        wp.config.log_level = wp.LOG_ERROR
        with _quiet_stderr_fd():
            _device_mod.init()
    else:
        _device_mod.init()
    try:
        return _device_mod.resolve_device(args.device)
    except ValueError as err:
        raise CLIError(str(err)) from None


# --------------------------------------------------------------------------- scene and planner


def _load(args):
    """The scene with the command line's planner and UAV overrides applied."""
    import afm

    scene = afm.load_scene(args.scene)
    planner, uav = {}, {}
    for key in ("step", "lambda0", "rho0", "sigma0", "integrator", "max_steps", "goal_tolerance", "formulation", "nearest"):
        v = getattr(args, key, None)
        if v is not None and not isinstance(v, list):
            planner[key] = v
    theta = getattr(args, "theta_deg", None)
    if theta is not None and not isinstance(theta, list):
        planner["theta"] = math.radians(theta)
    for key in ("speed", "safety_radius"):
        v = getattr(args, key, None)
        if v is not None and not isinstance(v, list):
            uav[key] = v
    changes = {}
    if planner:
        changes["planner"] = planner
    if uav:
        changes["uav"] = uav
    return scene.replace(**changes) if changes else scene


def _outdir(args) -> str:
    out = args.out
    try:
        os.makedirs(out, exist_ok=True)
    except OSError as err:
        raise CLIError(f"cannot create the output folder {out!r}: {err.strerror or err}") from None
    if not os.access(out, os.W_OK):
        raise CLIError(f"the output folder {out!r} is not writable")
    return out


def _labelled(path, formulation: str):
    return dataclasses.replace(path, params={**path.params, "formulation": formulation})


def _label(formulation: str) -> str:
    return {"afm": "afm (improved)", "ifds": "ifds (original)"}[formulation]


def _plan_paths(scene, args, progress):
    """The planned path(s): the scene's formulation, or afm and ifds with --compare."""
    import afm

    forms = ["afm", "ifds"] if getattr(args, "compare", False) else [scene.planner.formulation]
    paths = []
    for f in forms:
        progress.phase(f"planning ({f})")
        paths.append(_labelled(afm.plan(scene, device=args.device, formulation=f), f))
    return paths, [_label(f) for f in forms]


# --------------------------------------------------------------------------- subcommands


def cmd_plan(args) -> int:
    from . import export, plot

    scene = _load(args)
    out = _outdir(args)
    _start_warp(args)
    n = 2 if args.compare else 1
    progress = Progress(n + (0 if args.no_figures else 2) + 1, args.progress)
    paths, labels = _plan_paths(scene, args, progress)
    files = []
    if not args.no_figures:
        progress.phase("figure: scene")
        files += plot.save(plot.plot_scene(scene, paths, labels, title=f"{scene.name or 'scene'}: planned path"
                                           + ("s" if n > 1 else "")), os.path.join(out, "plan_scene"))
        progress.phase("figure: heights")
        files += plot.save(plot.plot_heights(paths, labels), os.path.join(out, "plan_heights"))
    progress.phase("writing")
    files.append(export.write_paths_csv(paths, os.path.join(out, "plan_paths.csv"), labels=labels))
    files.append(export.write_paths_json(paths, os.path.join(out, "plan_paths.json"), labels=labels, scene=scene,
                                         extra={"planner": _planner_dict(scene)}))
    files.append(export.write_paths_npz(paths, os.path.join(out, "plan_paths.npz"), labels=labels))
    progress.finish()
    _print_paths(paths, labels)
    _print_files(files)
    return 0


def _planner_dict(scene) -> dict:
    from .export import in_degrees

    return {**in_degrees(dataclasses.asdict(scene.planner)), "speed_mps": scene.uav.speed,
            "safety_radius_m": scene.uav.safety_radius}


def cmd_field(args) -> int:
    import afm

    from . import export, plot

    scene = _load(args)
    axis = "xyz".index(args.plane)
    lo, hi = scene.bounds
    offset = scene.start[axis] if args.offset is None else args.offset
    if not lo[axis] <= offset <= hi[axis]:
        raise CLIError(f"--offset {offset:g} m lies outside the scene's bounds on {args.plane}: [{lo[axis]:g}, {hi[axis]:g}] m")
    out = _outdir(args)
    _start_warp(args)
    with_slice = args.slice is not None
    progress = Progress(1 + with_slice + (0 if args.no_figures else 1) + 1, args.progress)
    progress.phase(f"tracing {args.grid[0] * args.grid[1]} streamlines (one launch)")
    seeds, res = afm.streamline_field(scene, plane=args.plane, offset=offset, shape=args.grid, device=args.device)
    sl = None
    if with_slice:
        progress.phase(f"field on a {args.slice[0]}x{args.slice[1]} slice (one launch)")
        sl = plot.field_slice(scene, plane=args.plane, offset=offset, shape=args.slice, device=args.device)
    files = []
    if not args.no_figures:
        progress.phase("figure: streamlines")
        files += plot.save(plot.plot_field(scene, seeds, res, plane=args.plane, offset=offset, slice=sl),
                           os.path.join(out, "field"))
    progress.phase("writing")
    f = os.path.join(out, "field_streamlines.npz")
    live = np.arange(res.points.shape[1])[None, :] < res.count[:, None]  # the buffers past count are unset
    np.savez_compressed(f, seeds_m=seeds, points_m=np.where(live[..., None], res.points, np.nan),
                        times_s=np.where(live, res.times, np.nan), count=res.count, status=res.status,
                        plane=args.plane, offset_m=offset)
    files.append(f)
    if sl is not None:
        f = os.path.join(out, "field_slice.npz")
        np.savez_compressed(f, h_m=sl.h, v_m=sl.v, deviation_mps=sl.deviation, speed_mps=sl.speed, inside=sl.inside,
                            plane=sl.plane, offset_m=sl.offset)
        files.append(f)
    lengths = np.array([np.linalg.norm(np.diff(res.points[i, : res.count[i]].astype(np.float64), axis=0), axis=1).sum()
                        for i in range(len(res))])
    ok = res.success
    counts = res.status_counts()
    summary = {
        "scene": scene.name,
        "source": scene.source,
        "plane": args.plane,
        "offset_m": offset,
        "grid": list(args.grid),
        "seeds": len(res),
        "status_counts": counts,
        "length_m": {"min": float(lengths[ok].min()) if ok.any() else None,
                     "median": float(np.median(lengths[ok])) if ok.any() else None,
                     "max": float(lengths[ok].max()) if ok.any() else None},
        "planner": _planner_dict(scene),
        "units": {"length": "m", "time": "s", "speed": "m/s"},
    }
    if sl is not None:
        summary["slice"] = {"shape": list(args.slice), "max_deviation_mps": float(np.nanmax(sl.deviation))
                            if np.isfinite(sl.deviation).any() else None}
    f = os.path.join(out, "field.json")
    with open(f, "w", encoding="utf-8") as fh:
        json.dump(export.jsonable(summary), fh, indent=1)
    files.append(f)
    progress.finish()
    rows = [{"status": k, "paths": v, "share": v / max(len(res), 1)} for k, v in counts.items() if v]
    print(f"{len(res)} streamlines from a {args.grid[0]}x{args.grid[1]} grid on {args.plane} = {offset:g} m "
          f"({scene.planner.formulation})")
    print(_table(rows, [("status", "status", "{}"), ("paths", "paths", "{}"), ("share", "share", "{:.1%}")]))
    if ok.any():
        print(f"reached: length min {lengths[ok].min():.3f} m, median {np.median(lengths[ok]):.3f} m, "
              f"max {lengths[ok].max():.3f} m")
    _print_files(files)
    return 0


SWEEP_KEYS = (  # (option dest, sweep keyword, table heading, to sweep value)
    ("formulation", "formulation", "formulation", str),
    ("lambda0", "lambda0", "λ0", float),
    ("rho0", "rho0", "ρ0", float),
    ("sigma0", "sigma0", "σ0", float),
    ("theta_deg", "theta", "θ (deg)", math.radians),
    ("safety_radius", "safety_radius", "D0 (m)", float),
    ("integrator", "integrator", "integrator", str),
    ("step", "step", "Δt (s)", float),
)


def cmd_sweep(args) -> int:
    import itertools

    import afm
    from afm import families
    from afm.scene import Planner, SceneError

    from . import export, plot

    scene = _load(args)
    lists = {}
    for dest, key, _, conv in SWEEP_KEYS:
        v = getattr(args, dest)
        if v is not None:
            lists[key] = [conv(x) for x in v]
    if not lists:
        lists["lambda0"] = list(DEFAULT_SWEEP_LAMBDA0)
    for key, vals in lists.items():  # check every value now: one line naming it if wrong
        for v in vals:
            try:
                if key == "safety_radius":
                    afm.UAV(speed=scene.uav.speed, safety_radius=v)
                else:
                    Planner(**{**scene.planner.__dict__, key: v})
            except SceneError as err:
                opt = next(d for d, k, _, _ in SWEEP_KEYS if k == key).replace("_", "-")
                raise CLIError(f"--{opt}: {err.value!r}: expected {err.expected}") from None
    out = _outdir(args)
    _start_warp(args)
    launch = [k for k in families.LAUNCH_KEYS if k in lists]
    combos = list(itertools.product(*(lists[k] for k in launch))) or [()]
    field_lists = {k: v for k, v in lists.items() if k not in families.LAUNCH_KEYS}
    per_launch = math.prod(len(v) for v in field_lists.values()) if field_lists else 1
    progress = Progress(len(combos) + (0 if args.no_figures else 1) + 1, args.progress)
    parts = []
    for c in combos:
        lkw = {k: [v] for k, v in zip(launch, c)}
        desc = ", ".join(f"{k} {v[0]}" for k, v in lkw.items())
        progress.phase(f"tracing {per_launch} paths (one launch{': ' + desc if desc else ''})")
        parts.append(afm.sweep(scene, device=args.device, **field_lists, **lkw))
    res = parts[0] if len(parts) == 1 else families._concat(parts)
    paths = res.paths()
    key = "lambda0" if "lambda0" in lists else next(iter(lists))
    labels = plot.sweep_labels(res, key)
    files = []
    if not args.no_figures:
        progress.phase("figure: sweep")
        files += plot.save(plot.plot_sweep(scene, res, key=key), os.path.join(out, "sweep"))
    progress.phase("writing")
    files.append(export.write_paths_csv(paths, os.path.join(out, "sweep_paths.csv"), labels=labels))
    files.append(export.write_paths_json(paths, os.path.join(out, "sweep_paths.json"), labels=labels, scene=scene,
                                         extra={"swept": export.in_degrees(lists), "planner": _planner_dict(scene)}))
    files.append(export.write_paths_npz(paths, os.path.join(out, "sweep_paths.npz"), labels=labels))
    progress.finish()
    extra_cols, extra = [], []
    for dest, k, head, _ in SWEEP_KEYS:
        if k in lists:
            extra_cols.append((k, head, "{:g}" if k not in ("formulation", "integrator") else "{}"))
    for prm in res.params:
        row = {}
        for _, k, _, _ in SWEEP_KEYS:
            if k in prm:
                row[k] = math.degrees(prm[k]) if k == "theta" else prm[k]
        extra.append(row)
    _print_paths(paths, [str(i + 1) for i in range(len(paths))], extra_cols, extra)
    _print_files(files)
    return 0


def _thrust_params(args):
    from . import thrust as th

    if args.threshold is not None and args.strategy != "threshold":
        raise CLIError(f"--threshold is used only with --strategy threshold; got --strategy {args.strategy}")
    try:
        return th.ThrustParams(
            mass_kg=args.mass, thrust_max_N=args.thrust_max, levels=args.levels, interval_s=args.interval,
            threshold_Ns=DEFAULT_THRESHOLD_NS if args.threshold is None else args.threshold,
            mass_flow_gps=args.mass_flow, gravity_mps2=args.gravity,
        )
    except (TypeError, ValueError) as err:
        raise CLIError(str(err)) from None


def cmd_thrust(args) -> int:
    from . import export, plot
    from . import thrust as th

    scene = _load(args)
    prm = _thrust_params(args)
    if args.timing != "cruise" and args.cruise_speed is not None:
        raise CLIError("--cruise-speed is used only with --timing cruise")
    speed = (args.cruise_speed or scene.uav.speed) if args.timing == "cruise" else None
    out = _outdir(args)
    _start_warp(args)
    progress = Progress(4 + bool(args.compare) + (0 if args.no_figures else 1), args.progress)
    progress.phase("planning")
    import afm

    path = _labelled(afm.plan(scene, device=args.device), scene.planner.formulation)
    label = _label(scene.planner.formulation)
    if len(path.points) < 2:
        raise CLIError(f"the planned path has {len(path.points)} point(s) ({path.status.name}); nothing to fit")
    if path.status != afm.Status.reached:
        print(f"afm: warning: the planned path ended {path.status.name} {path.length:.2f} m along, short of the "
              "goal; the thrust is fitted to that part", file=sys.stderr)
    progress.phase("thrust demand F*(t)")
    demand = th.thrust_demand(path.points[None], None, scene.planner.step, prm, timing=args.timing, speed=speed,
                              ends=args.ends)
    progress.phase(f"fitting ({args.strategy}, one launch)")
    fit = th.fit_thrust(demand, strategy=args.strategy, threshold=None, rounding=args.rounding,
                        error_scope=args.error_scope, device=args.device)
    flight = th.fly(fit)
    rows = None
    if args.compare:
        progress.phase("comparing strategies")
        rows = th.compare_strategies(demand, args.thresholds, rounding=args.rounding, error_scope=args.error_scope,
                                     device=args.device)
    files = []
    if not args.no_figures:
        progress.phase("figure: thrust")
        files += plot.save(plot.plot_thrust(fit, 0), os.path.join(out, "thrust"))
    progress.phase("writing")
    law = th.format_switch_law(fit, 0)
    f = os.path.join(out, "thrust_switch_law.csv")
    th.write_switch_law_csv(fit, f)
    files.append(f)
    f = os.path.join(out, "thrust_switch_law.json")
    th.write_switch_law_json(fit, f)
    files.append(f)
    f = os.path.join(out, "thrust_switch_law.txt")
    with open(f, "w", encoding="utf-8") as fh:
        fh.write(law + "\n")
    files.append(f)
    m = int(demand.interval_count[0])
    n = int(demand.sample_count[0])
    f = os.path.join(out, "thrust_fit.npz")
    np.savez_compressed(
        f, sample_times_s=demand.times_s[0, :n], positions_m=demand.positions_m[0, :n], force_N=demand.force_N[0, :n],
        interval_start_s=np.arange(m) * prm.interval_s, impulse_Ns=demand.impulse_Ns[0, :m],
        level=fit.level[0, :m], thrust_N=fit.thrust_N[0, :m], error_Ns=fit.error_Ns[0, :m],
        flags=fit.flags[0, :m], flown_m=flight.positions_m[0, :n],
    )
    files.append(f)
    doc = {
        "path": export.path_record(path, 0, label),
        "params": dataclasses.asdict(prm),
        "fit": {"strategy": fit.strategy, "threshold_Ns": fit.threshold_Ns, "rounding": fit.rounding,
                "error_scope": fit.error_scope, "timing": demand.timing, "ends": demand.ends,
                "status": th.PathStatus(int(fit.status[0])).name.lower(), "message": fit.message[0],
                "intervals": m, "device": fit.device},
        "flight": flight.summary(0),
        "switch_law": law,
        "compare": rows,
        "units": {"length": "m", "time": "s", "force": "N", "impulse": "N·s", "fuel": "g", "mass": "kg"},
    }
    f = os.path.join(out, "thrust.json")
    with open(f, "w", encoding="utf-8") as fh:
        json.dump(export.jsonable(doc), fh, indent=1)
    files.append(f)
    progress.finish()
    _print_paths([path], [label])
    print()
    print(law)
    print()
    s = flight.summary(0)
    s["message"] = fit.message[0]
    print(_table([s], [
        ("status", "fit", "{}"), ("max_deviation_m", "max dev (m)", "{:.4g}"), ("rms_deviation_m", "rms dev (m)", "{:.4g}"),
        ("final_error_m", "final err (m)", "{:.4g}"), ("peak_impulse_error_Ns", "peak |ΔI| (N·s)", "{:.4g}"),
        ("switches", "switches", "{}"), ("fuel_g", "fuel (g)", "{:.4g}"), ("fuel_continuous_g", "fuel F* (g)", "{:.4g}"),
    ]))
    if fit.message[0] != "ok":
        print(f"note: {fit.message[0]}")
    if rows:
        print()
        print(th.format_table(rows))
    _print_files(files)
    return 0


def cmd_export(args) -> int:
    from . import export

    scene = _load(args)
    out = _outdir(args)
    _start_warp(args)
    progress = Progress((2 if args.compare else 1) + 3, args.progress)
    paths, labels = _plan_paths(scene, args, progress)
    opts = dict(labels=labels, tube_radius=args.tube_radius, resolution=args.resolution, clip_ground=not args.no_clip)
    files = []
    progress.phase("meshes: GLB")
    files.append(export.write_glb(scene, paths, os.path.join(out, "scene.glb"), **opts))
    progress.phase("meshes: PLY")
    files.append(export.write_ply(scene, paths, os.path.join(out, "scene.ply"), **opts))
    progress.phase("waypoints: CSV, JSON")
    files.append(export.write_paths_csv(paths, os.path.join(out, "paths.csv"), labels=labels))
    files.append(export.write_paths_json(paths, os.path.join(out, "paths.json"), labels=labels, scene=scene,
                                         extra={"planner": _planner_dict(scene)}))
    progress.finish()
    _print_paths(paths, labels)
    _print_files(files)
    return 0


# --------------------------------------------------------------------------- the parser


def _common(sweep: bool = False) -> argparse.ArgumentParser:
    p = _Parser(add_help=False)
    p.add_argument("scene", help="scene file (TOML, lengths in m; see scenes/table1.toml)")
    g = p.add_argument_group("common options")
    g.add_argument("--device", type=_device, default="cpu", metavar="{cpu,cuda,cuda:N}",
                   help="Warp device to run the kernels on (default: cpu)")
    if sweep:
        g.add_argument("--formulation", type=_listof(str, ("afm", "ifds")), metavar="LIST",
                       help="formulations to sweep, comma-separated from afm (the paper's improved method) and "
                            "ifds (the original IFDS) (default: the scene's)")
    else:
        g.add_argument("--formulation", choices=("afm", "ifds"),
                       help="afm (the paper's improved method) or ifds (the original IFDS) (default: the scene's)")
    g.add_argument("-o", "--out", default=DEFAULT_OUT, metavar="DIR",
                   help=f"output folder, created if needed (default: {DEFAULT_OUT}/)")
    g.add_argument("--progress", choices=("auto", "on", "off"), default="auto",
                   help="progress bar on stderr: auto (when stderr is a terminal), on, off (default: auto)")
    g.add_argument("--verbose", action="store_true", help="let Warp print its start-up and compile messages")
    g.add_argument("--traceback", action="store_true", help="on an error, show the Python traceback (for bug reports)")
    pl = p.add_argument_group("planner and UAV (override the scene file)" + ("; lists are swept" if sweep else ""))
    if sweep:
        pl.add_argument("--lambda0", type=_listof(_real("dimensionless", 0.0)), metavar="LIST",
                        help="λ0 values, saturation threshold of λ (dimensionless, >= 0; 0: λ = sign(s)); "
                             f"default when nothing else is swept: {','.join(f'{v:g}' for v in DEFAULT_SWEEP_LAMBDA0)}")
        pl.add_argument("--rho0", type=_listof(_real("dimensionless", 0.0, True)), metavar="LIST",
                        help="ρ0 values, repulsive parameter (dimensionless, > 0)")
        pl.add_argument("--sigma0", type=_listof(_real("dimensionless", 0.0, True)), metavar="LIST",
                        help="σ0 values, tangential parameter (dimensionless, > 0)")
        pl.add_argument("--theta-deg", type=_listof(_real("deg", -360.0, high=360.0)), metavar="LIST",
                        help="θ values, IFDS tangent direction angle (deg)")
        pl.add_argument("--safety-radius", type=_listof(_real("m", 0.0, True)), metavar="LIST",
                        help="D0 values, the UAV's safety radius (m, > 0)")
        pl.add_argument("--integrator", type=_listof(str, ("euler", "rk4")), metavar="LIST",
                        help="integrators, from euler and rk4 (one launch each)")
        pl.add_argument("--step", type=_listof(_real("s", 0.0, True)), metavar="LIST",
                        help="integration steps Δt (s, > 0; one launch each)")
    else:
        pl.add_argument("--lambda0", type=_real("dimensionless", 0.0), metavar="L",
                        help="saturation threshold λ0 of λ (dimensionless, >= 0; 0: λ = sign(s))")
        pl.add_argument("--rho0", type=_real("dimensionless", 0.0, True), metavar="R",
                        help="repulsive parameter ρ0 (dimensionless, > 0)")
        pl.add_argument("--sigma0", type=_real("dimensionless", 0.0, True), metavar="S",
                        help="tangential parameter σ0 (dimensionless, > 0)")
        pl.add_argument("--theta-deg", type=_real("deg", -360.0, high=360.0), metavar="DEG",
                        help="IFDS tangent direction angle θ (deg; 0 around, 90 over)")
        pl.add_argument("--safety-radius", type=_real("m", 0.0, True), metavar="M",
                        help="the UAV's safety radius D0 (m, > 0)")
        pl.add_argument("--integrator", choices=("euler", "rk4"), help="path integrator")
        pl.add_argument("--step", type=_real("s", 0.0, True), metavar="S", help="integration step Δt (s, > 0)")
    pl.add_argument("--speed", type=_real("m/s", 0.0, True), metavar="V",
                    help="the UAV's cruise speed C, speed of the target flow (m/s, > 0)")
    pl.add_argument("--max-steps", type=_integer(1), metavar="N", help="step cap per path (integer >= 1)")
    pl.add_argument("--goal-tolerance", type=_real("m", 0.0, True), metavar="M",
                    help="the goal counts as reached within this distance (m, > 0)")
    pl.add_argument("--nearest", type=_integer(0), metavar="M",
                    help="per point only the M nearest obstacles enter the field (1..16; 0: all, exact)")
    return p


def build_parser() -> argparse.ArgumentParser:
    """The ``afm`` argument parser with its subcommands."""
    from . import __version__

    parser = _Parser(
        prog=PROG,
        description="3-D UAV path planning with the artificial fluid method (Qi, Li and Ke 2020) on Warp kernels. "
                    "Units: m, s, m/s, deg on the command line; N, N·s, kg, g for thrust.",
        epilog="Run 'afm COMMAND --help' for a command's options. docs/cli.md has examples.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True

    p = sub.add_parser("plan", parents=[_common()], help="plan the path from start to goal",
                       description="Plan the path from the scene's start to its goal. Writes plan_paths.csv/json/npz "
                                   "and the figures plan_scene and plan_heights (PNG, SVG).")
    p.add_argument("--compare", action="store_true",
                   help="plan with both formulations, afm (red) and ifds (blue), as in the paper's Figs. 1-3")
    p.add_argument("--no-figures", action="store_true", help="write no PNG/SVG figures")
    p.set_defaults(run=cmd_plan)

    p = sub.add_parser("field", parents=[_common()], help="streamlines from a seed grid over a plane",
                       description="Trace streamlines from a regular seed grid over a plane of the scene's bounds "
                                   "(one launch) and map |v_d - v_T| on that plane. Writes field_streamlines.npz, "
                                   "field_slice.npz, field.json and the figure field (PNG, SVG).")
    p.add_argument("--plane", choices=("x", "y", "z"), default="z", help="the axis normal to the seed plane")
    p.add_argument("--offset", type=_real("m"), metavar="M",
                   help="the plane's coordinate on its normal axis (m; default: the start's)")
    p.add_argument("--grid", type=_grid, default=(24, 24), metavar="NUxNV",
                   help="seeds along the plane's two axes (count x count; default: 24x24)")
    p.add_argument("--slice", type=_grid, default=(120, 120), metavar="NHxNV",
                   help="grid of the |v_d - v_T| map (points x points; default: 120x120)")
    p.add_argument("--no-slice", dest="slice", action="store_const", const=None, help="skip the |v_d - v_T| map")
    p.add_argument("--no-figures", action="store_true", help="write no PNG/SVG figures")
    p.set_defaults(run=cmd_field)

    p = sub.add_parser("sweep", parents=[_common(sweep=True)], help="a family of paths over parameter lists",
                       description="Trace every combination of the listed parameter values (comma-separated lists), "
                                   "e.g. --lambda0 0.5,0.2,0.05,0 --formulation afm,ifds. Field parameters vary inside "
                                   "one launch; integrator and step need one launch each. Writes sweep_paths.csv/json/"
                                   "npz and the figure sweep (PNG, SVG; one colour per λ0).")
    p.add_argument("--no-figures", action="store_true", help="write no PNG/SVG figures")
    p.set_defaults(run=cmd_sweep)

    p = sub.add_parser("thrust", parents=[_common()], help="fit constant thrust to the planned path",
                       description="Plan the path, compute its continuous thrust demand F*(t) and fit the constant-"
                                   "thrust switch law (paper Section 4, eq. 56; docs/thrust.md). Prints the law; "
                                   "writes thrust_switch_law.csv/json/txt, thrust_fit.npz, thrust.json and the figure "
                                   "thrust (PNG, SVG).")
    t = p.add_argument_group("thruster and fit")
    t.add_argument("--mass", type=_real("kg", 0.0, True), default=1.5, metavar="KG", help="vehicle mass m (kg; default: 1.5)")
    t.add_argument("--thrust-max", type=_real("N", 0.0, True), default=2.0, metavar="N",
                   help="maximum thrust F̂ per axis (N; default: 2)")
    t.add_argument("--levels", type=_integer(1), default=20, metavar="N",
                   help="number of non-zero thrust levels N: thrust L·F̂/N, L = 0..N (default: 20)")
    t.add_argument("--interval", type=_real("s", 0.0, True), default=0.5, metavar="S",
                   help="shortest switching interval ΔT (s; default: 0.5)")
    t.add_argument("--threshold", type=_real("N·s", 0.0), default=None, metavar="NS",
                   help=f"impulse-compensation threshold γ (N·s, >= 0; default: {DEFAULT_THRESHOLD_NS}; "
                        "only with --strategy threshold)")
    t.add_argument("--mass-flow", type=_real("g/s", 0.0, True), default=1.0, metavar="GPS",
                   help="propellant mass flow at full thrust p0 (g/s; default: 1)")
    t.add_argument("--gravity", type=_real("m/s²", 0.0), default=0.0, metavar="G",
                   help="gravity g along -z (m/s²; default: 0, gravity left out as in the paper)")
    t.add_argument("--strategy", choices=("threshold", "every", "none"), default="threshold",
                   help="threshold: compensate when the error passes γ; every: at every interval; none: eq. 24 only "
                        "(default: threshold)")
    t.add_argument("--rounding", choices=("nearest", "floor"), default="nearest",
                   help="compensation levels m₂: nearest integer or integer part of the error (default: nearest)")
    t.add_argument("--error-scope", choices=("path", "arc"), default="path",
                   help="carry the impulse error along the path, or restart it at each thrust arc (default: path)")
    t.add_argument("--timing", choices=("integration", "cruise"), default="integration",
                   help="sample times: the tracer's own (k·Δt), or resampled at constant speed (default: integration)")
    t.add_argument("--cruise-speed", type=_real("m/s", 0.0, True), metavar="V",
                   help="speed for --timing cruise (m/s; default: the UAV's speed)")
    t.add_argument("--ends", choices=("free", "rest"), default="free",
                   help="spline end conditions: free (natural) or rest (zero velocity at both ends) (default: free)")
    t.add_argument("--compare", action="store_true",
                   help="also compare the strategies none, every and threshold (for each --thresholds value)")
    t.add_argument("--thresholds", type=_listof(_real("N·s", 0.0)), metavar="LIST",
                   help="γ values for --compare (N·s, comma-separated; default: 1, 2 and 4 level impulses F̂ΔT/N)")
    p.add_argument("--no-figures", action="store_true", help="write no PNG/SVG figures")
    p.set_defaults(run=cmd_thrust)

    p = sub.add_parser("export", parents=[_common()], help="scene and paths as GLB, PLY, CSV, JSON",
                       description="Plan the path and export the scene: obstacles as triangle meshes from their "
                                   "parametric surface and paths as tubes (and lines in GLB) to scene.glb and scene.ply "
                                   "(one combined mesh); waypoints to paths.csv (path, index, t_s, x_m, y_m, z_m) "
                                   "with paths.json (status per path). 1 unit = 1 m.")
    p.add_argument("--compare", action="store_true", help="export the paths of both formulations, afm and ifds")
    p.add_argument("--tube-radius", type=_real("m", 0.0, True), default=0.15, metavar="M",
                   help="radius of the path tubes (m; default: 0.15)")
    p.add_argument("--resolution", type=_integer(4), default=48, metavar="N",
                   help="azimuth and meridian samples per obstacle mesh (integer >= 4; default: 48)")
    p.add_argument("--no-clip", action="store_true",
                   help="keep the obstacles' parts below the floor of the scene's bounds (default: cut them there)")
    p.set_defaults(run=cmd_export)

    p = sub.add_parser("study", help="Monte Carlo study over random scenes (see 'afm study --help')", add_help=False,
                       description="Monte Carlo scenario study; every option is afm.studies' (run 'afm study --help').")
    p.add_argument("rest", nargs=argparse.REMAINDER)
    p.set_defaults(run=lambda a: _delegate("afm.studies", a.rest), traceback=False)

    p = sub.add_parser("bench", help="benchmarks: NumPy | Warp cpu | Warp cuda (see 'afm bench --help')", add_help=False,
                       description="Benchmarks; every option is afm.bench's (run 'afm bench --help').")
    p.add_argument("rest", nargs=argparse.REMAINDER)
    p.set_defaults(run=lambda a: _delegate("afm.bench", a.rest), traceback=False)
    return parser


_DELEGATED = {"study": "afm.studies", "bench": "afm.bench"}  # commands with their own parsers


def _delegate(module: str, argv: list) -> int:
    """Run another module's ``main(argv)`` (its own parser, errors and exit codes)."""
    import importlib

    try:
        return int(importlib.import_module(module).main(list(argv)) or 0)
    except SystemExit as err:  # argparse inside the module: --help (0) or a usage error (2)
        return int(err.code or 0) if not isinstance(err.code, str) else 2


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def main(argv=None) -> int:
    """Run the ``afm`` command line with ``argv`` (default: sys.argv[1:]); return the exit status."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in _DELEGATED:
        return _delegate(_DELEGATED[argv[0]], argv[1:])
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except CLIError as err:
        print(f"{PROG}: error: {_one_line(err)}", file=sys.stderr)
        return 2
    except SystemExit as err:  # --help, --version
        return int(err.code or 0) if not isinstance(err.code, str) else 2
    try:
        return int(args.run(args) or 0)
    except (CLIError, ValueError) as err:  # SceneError and the library's checks are ValueErrors
        if args.traceback:
            raise
        print(f"{PROG}: error: {_one_line(err)}", file=sys.stderr)
        return 2
    except MemoryError as err:
        if args.traceback:
            raise
        print(f"{PROG}: error: out of host memory ({_one_line(err) or 'an allocation failed'}); expected a smaller "
              "problem (fewer points, seeds or steps, a coarser grid)", file=sys.stderr)
        return 2
    except OSError as err:
        if args.traceback:
            raise
        where = f" {err.filename!r}" if getattr(err, "filename", None) else ""
        print(f"{PROG}: error: cannot write{where}: {_one_line(err.strerror or err)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{PROG}: error: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
