"""Tests of afm.studies: the spec checks, one-process runs, a 2-worker local Dask cluster,
identical tables across worker counts, retries, and a study killed with SIGKILL then resumed.

Small studies (10 scenarios of 5-8 obstacles, max_steps 150, chunks of 2) keep it fast.
The module fixture runs the one-process baseline first, which also warms Warp's kernel
cache (~/.cache/warp) before any worker process or subprocess starts.
"""

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

try:
    import afm  # noqa: F401
except ImportError:  # a plain source checkout run as `pytest` from anywhere
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import afm
from afm.device import available_devices
from afm import studies as st
from afm.scene import Planner

ROOT = Path(afm.__file__).resolve().parents[1]
ARGS = [
    "--scenarios", "10", "--obstacles", "5-8", "--variants", "afm,ifds", "--lambda0", "0.1",
    "--seed", "3", "--max-steps", "150", "--chunk", "2", "--quiet",
]
PAIRS = {(i, v) for i in range(10) for v in range(2)}

try:
    import dask.distributed  # noqa: F401

    HAVE_DASK = True
except ImportError:
    HAVE_DASK = False
needs_dask = pytest.mark.skipif(not HAVE_DASK, reason="dask[distributed] is not installed")


def make_spec(**kw):
    base = dict(
        scenarios=10,
        seed=3,
        scenes=st.SceneSpec(obstacles=(5, 8)),
        variants={"formulation": ["afm", "ifds"], "lambda0": [0.1]},
        planner=Planner(max_steps=150),
        chunk=2,
    )
    base.update(kw)
    return st.StudySpec(**base)


def pairs(rows):
    return [(int(r["scenario"]), int(r["variant"])) for r in rows]


@pytest.fixture(scope="module")
def baseline(tmp_path_factory):
    out = tmp_path_factory.mktemp("baseline") / "study"
    return st.run_study(make_spec(), out, progress=False)


# --------------------------------------------------------------------------- one process


def test_baseline_table_and_files(baseline):
    res = baseline
    assert res.complete and res.chunks_run == tuple(range(5)) and res.chunks_skipped == ()
    assert len(res.rows) == 20 and pairs(res.rows) == sorted(PAIRS)
    assert list(res.rows[0]) == list(st.COLUMNS)
    for key in ("manifest", "table", "summary", "success_plot", "length_plot"):
        assert os.path.isfile(res.files[key]), key
    assert st.deterministic(st.load_table(res.files["table"])) == st.deterministic(res.rows)
    for r in res.rows:
        assert r["status"] in {s.name for s in afm.Status}
        assert 5 <= int(r["obstacles"]) <= 8
        assert r["success"] == ("1" if r["status"] == "reached" else "0")
        length, straight = float(r["length_m"]), float(r["straight_m"])
        assert math.isclose(float(r["length_ratio"]), length / straight)
        if r["success"] == "1":
            assert length >= straight - 0.5  # goal tolerance 0.5 m
            assert r["thrust_status"] in {"ok", "saturated", "capped", "too_short"}
            assert float(r["fuel_g"]) >= 0 and float(r["max_deviation_m"]) >= 0
        else:
            assert r["thrust_status"] == r["fuel_g"] == ""
    # the rows of one scenario share its scene
    for i in range(10):
        a, b = (r for r in res.rows if int(r["scenario"]) == i)
        assert (a["obstacles"], a["straight_m"], a["wall_s"]) == (b["obstacles"], b["straight_m"], b["wall_s"])
        assert (a["formulation"], b["formulation"]) == ("afm", "ifds")


def test_summary(baseline):
    s = json.loads(Path(baseline.files["summary"]).read_text())
    assert s["rows"] == 20 and s["run"]["complete"] and s["spec"] == make_spec().to_dict()
    assert [v["name"] for v in s["variants"]] == ["afm", "ifds"]
    for v in s["variants"]:
        rows = [r for r in baseline.rows if int(r["variant"]) == v["variant"]]
        k = sum(r["success"] == "1" for r in rows)
        assert v["successes"] == k and v["scenarios"] == 10 and v["success_rate"] == k / 10
        assert v["success_ci95"] == list(st.wilson_interval(k, 10))
        lr = v["metrics_of_reached"]["length_ratio"]
        assert lr["n"] == k
        if k:
            assert lr["q05"] <= lr["q25"] <= lr["median"] <= lr["q75"] <= lr["q95"]


def test_wilson_interval():
    lo, hi = st.wilson_interval(5, 10)
    assert math.isclose(lo, 0.2366, abs_tol=1e-4) and math.isclose(hi, 0.7634, abs_tol=1e-4)
    assert st.wilson_interval(0, 10)[0] == 0.0 and math.isclose(st.wilson_interval(0, 10)[1], 0.2775, abs_tol=1e-4)
    assert math.isclose(st.wilson_interval(10, 10)[0], 0.7225, abs_tol=1e-4)
    assert st.wilson_interval(0, 0) == (0.0, 1.0)


def test_cli_spec_equals_api_spec(tmp_path):
    args = st.build_parser().parse_args(ARGS + ["-o", str(tmp_path)])
    assert st.spec_from_args(args).to_dict() == make_spec().to_dict()
    assert st.StudySpec.from_dict(make_spec().to_dict()) == make_spec()


def test_scene_controls():
    spec = make_spec()
    a, b = st.study_scene(spec, 4), st.study_scene(spec, 4)
    assert a == b  # (seed, index) gives the same scene
    assert st.study_scene(spec, 5) != a
    dens = st.SceneSpec(density=10.0)  # 10 per 1000 m² of a 40 m × 40 m floor: mean 16
    ks = [dens.generate(1, i).obstacles.__len__() for i in range(30)]
    assert 8 < sum(ks) / len(ks) < 24
    gap = st.SceneSpec(obstacles=(6, 6), min_gap=0.0, size=(1.0, 2.0))
    scene = gap.generate(2, 0)
    assert len(scene.obstacles) == 6 and st._overlapping_pairs(scene) == 0
    flying = st.SceneSpec(obstacles=(6, 6), ground=False, shapes=("sphere",)).generate(2, 1)
    assert {o.shape for o in flying.obstacles} == {"sphere"} and any(o.center[2] > 0 for o in flying.obstacles)


def test_progress_bar_on_stderr(tmp_path, capsys):
    st.run_study(make_spec(scenarios=3), tmp_path / "p", progress=True, plots=False)
    cap = capsys.readouterr()
    assert "study [" in cap.err and "3/3 scenarios" in cap.err and "study [" not in cap.out


# --------------------------------------------------------------------------- bad specs


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(scenarios=-1), r"scenarios: got -1; expected an integer >= 0"),
        (dict(chunk=0), r"chunk: got 0; expected an integer >= 1"),
        (dict(seed=-5), r"seed: got -5"),
        (dict(scenes={"obstacles": (3, 2)}), r"scenes.obstacles: got \(3, 2\)"),
        (dict(variants={"formulation": ["afm", "potential"]}), r"variants\['formulation'\]: got 'potential'; expected one of afm, ifds"),
        (dict(variants={"gamma": [1.0]}), r"variants: got 'gamma'; expected a variant key: one of formulation, lambda0"),
        (dict(variants={"lambda0": [0.1, -0.2]}), r"variants\['lambda0'\]: got -0.2; expected a finite number >= 0"),
        (dict(variants={"integrator": ["rk45"]}), r"variants\['integrator'\]: got 'rk45'; expected one of euler, rk4"),
        (dict(variants={"step": []}), r"variants\['step'\]: got \[\]; expected at least one value"),
        (dict(device="gpu"), r"device: got 'gpu'; expected a Warp device name"),
        (dict(variants={"step": [1.0, 1e-12]}), r"variants\['step'\]: got 1e-12; expected a step the tracer holds"),
    ],
)
def test_bad_spec_refused(kw, match):
    with pytest.raises(ValueError, match=match):
        make_spec(**kw)


def test_bad_scene_spec_refused():
    with pytest.raises(st.StudyError, match=r"scenes.obstacles\[0\]: got -2; expected an integer >= 0"):
        st.SceneSpec(obstacles=(-2, 5))
    with pytest.raises(st.StudyError, match=r"scenes.shapes: got 'torus'"):
        st.SceneSpec(shapes=("sphere", "torus"))
    with pytest.raises(st.StudyError, match=r"scenes.density: .*give one of them"):
        st.SceneSpec(obstacles=(1, 2), density=3.0)
    # bounded work per scene (a density of 1e9 built 1.6e9 obstacles), boxes the kernels hold
    with pytest.raises(st.StudyError, match=r"scenes.obstacles: got \(5, 20000\); .*<= 10000"):
        st.SceneSpec(obstacles=(5, 20000))
    with pytest.raises(st.StudyError, match=r"scenes.density: got 1000000000.0; expected at most 6250 obstacles"):
        st.SceneSpec(density=1e9)
    with pytest.raises(st.StudyError, match=r"scenes.box: .*within ±1e\+18"):
        st.SceneSpec(box=((0, 0, 0), (1e30, 1, 1)))
    with pytest.raises(st.StudyError, match=r"scenes.box: .*widened"):
        st.SceneSpec(box=((0, 0, 0), (7e17, 40, 10)))  # its scenes' bounds would reach 1.05e18
    with pytest.raises(st.StudyError, match=r"scenes.shapes: got \['cone', 'cone'\]; expected distinct shapes"):
        st.SceneSpec(shapes=("cone", "cone"))


@pytest.mark.parametrize(
    "extra, match",
    [
        (["--scenarios", "-3"], "scenarios: got -3"),
        (["--obstacles=-2-5"], r"scenes.obstacles\[0\]: got -2"),
        (["--variants", "afm,apf"], "got 'apf'; expected one of afm, ifds"),
        (["--integrator", "rk45"], "got 'rk45'"),
        (["--obstacles", "seven"], "expected N or LO-HI"),
        (["--device", "tpu"], "device: got 'tpu'"),
        (["--workers", "0"], "workers: got 0"),
    ],
)
def test_cli_errors_one_line_exit_2(tmp_path, capsys, extra, match):
    import re

    code = st.main(ARGS + ["-o", str(tmp_path / "x")] + extra)
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and err.startswith("afm study: error: ") and re.search(match, err), err
    assert not (tmp_path / "x" / "chunks").exists()


def test_resume_with_other_spec_refused(baseline, tmp_path):
    with pytest.raises(st.StudyError, match=r"another spec \(scenarios: 10 there, 12 here\)"):
        st.run_study(make_spec(scenarios=12), baseline.out, progress=False)
    (tmp_path / "manifest.json").write_text("[]")
    with pytest.raises(st.StudyError, match=r"a manifest.json holding a JSON object \(it holds a list\)"):
        st.run_study(make_spec(), tmp_path, progress=False)


def test_without_dask_workers_refused(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "dask", None)  # import dask fails as if not installed
    monkeypatch.setitem(sys.modules, "dask.distributed", None)
    with pytest.raises(ImportError, match=r"dask is not installed.*pip install afm\[dask\]"):
        st.run_study(make_spec(), tmp_path / "a", workers=2, progress=False)
    assert st.main(ARGS + ["-o", str(tmp_path / "b"), "--workers", "2"]) == 2
    assert "dask is not installed" in capsys.readouterr().err
    # the one-process path needs no dask
    res = st.run_study(make_spec(scenarios=2), tmp_path / "c", progress=False, plots=False)
    assert res.complete and len(res.rows) == 4


# --------------------------------------------------------------------------- retries (one process)


def test_local_chunk_retried_once_then_failed(baseline, tmp_path, monkeypatch):
    real = st.run_chunk
    calls = []

    def flaky(spec, chunk, progress=None):
        calls.append(chunk)
        if chunk == 1 and calls.count(1) == 1:
            raise RuntimeError("transient")
        return real(spec, chunk, progress)

    monkeypatch.setattr(st, "run_chunk", flaky)
    res = st.run_study(make_spec(), tmp_path / "flaky", progress=False, plots=False)
    assert res.complete and calls.count(1) == 2
    assert st.deterministic(res.rows) == st.deterministic(baseline.rows)

    def broken(spec, chunk, progress=None):
        if chunk == 3:
            raise RuntimeError("chunk 3 is broken")
        return real(spec, chunk, progress)

    monkeypatch.setattr(st, "run_chunk", broken)
    out = tmp_path / "broken"
    res = st.run_study(make_spec(), out, progress=False, plots=False)
    assert not res.complete and [c for c, _ in res.chunks_failed] == [3]
    assert "chunk 3 is broken" in res.chunks_failed[0][1]
    assert (out / "chunks" / "chunk-00003.failed.txt").is_file()
    assert set(pairs(res.rows)) == PAIRS - {(i, v) for i in (6, 7) for v in (0, 1)}
    assert json.loads((out / "summary.json").read_text())["run"]["complete"] is False
    # a rerun retries only the failed chunk and completes the table
    monkeypatch.setattr(st, "run_chunk", real)
    res = st.run_study(make_spec(), out, progress=False, plots=False)
    assert res.complete and res.chunks_run == (3,) and res.chunks_skipped == (0, 1, 2, 4)
    assert not (out / "chunks" / "chunk-00003.failed.txt").exists()
    assert st.deterministic(res.rows) == st.deterministic(baseline.rows)


# --------------------------------------------------------------------------- kill and resume


def test_sigkill_then_resume(baseline, tmp_path):
    out = tmp_path / "killed"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]),
           st.PAUSE_ENV: "0.5"}  # 0.5 s after each chunk: the kill lands mid-run
    proc = subprocess.Popen([sys.executable, "-m", "afm.studies", *ARGS, "--no-plots", "-o", str(out)],
                            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    chunks = out / "chunks"
    deadline = time.monotonic() + 60
    try:
        while not (chunks.is_dir() and any(chunks.glob("chunk-*.csv"))):
            assert proc.poll() is None, f"the study ended before it was killed: {proc.stderr.read().decode()}"
            assert time.monotonic() < deadline, "no chunk file appeared within 60 s"
            time.sleep(0.01)
        proc.send_signal(signal.SIGKILL)
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait()
        proc.stderr.close()
    assert proc.returncode == -signal.SIGKILL
    done = sorted(chunks.glob("chunk-*.csv"))
    assert 1 <= len(done) < 5 and not (out / "results.csv").exists()
    before = {p.name: p.read_bytes() for p in done}

    args = st.build_parser().parse_args(ARGS + ["-o", str(out)])
    res = st.run_study(st.spec_from_args(args), out, progress=False, plots=False)
    assert res.complete and len(res.chunks_skipped) == len(done)
    assert {p.name: p.read_bytes() for p in done} == before  # finished chunks were not redone
    table = st.load_table(out / "results.csv")
    assert len(table) == 20 and len(set(pairs(table))) == 20 and set(pairs(table)) == PAIRS
    assert st.deterministic(table) == st.deterministic(baseline.rows)
    # a second resume has nothing to do
    again = st.run_study(st.spec_from_args(args), out, progress=False, plots=False)
    assert again.chunks_run == () and st.deterministic(again.rows) == st.deterministic(table)
    # a chunk file holding another chunk's rows (the right header and count), a row whose
    # scenario is no integer, or a row cut short, is not finished: run again and rewritten
    first, second, third = (chunks / f"chunk-0000{c}.csv" for c in range(3))
    first.write_bytes(second.read_bytes())
    text = second.read_text(encoding="utf-8").splitlines(keepends=True)
    second.write_text(text[0] + "x" + text[1] + "".join(text[2:]), encoding="utf-8")
    text = third.read_text(encoding="utf-8").splitlines(keepends=True)
    third.write_text("".join(text[:-1]) + text[-1].rstrip("\r\n").rsplit(",", 1)[0] + "\r\n", encoding="utf-8")
    fixed = st.run_study(st.spec_from_args(args), out, progress=False, plots=False)
    assert sorted(fixed.chunks_run) == [0, 1, 2] and st.deterministic(fixed.rows) == st.deterministic(table)


# --------------------------------------------------------------------------- Dask


@needs_dask
def test_two_dask_workers_identical_table(baseline, tmp_path):
    res = st.run_study(make_spec(), tmp_path / "dask2", workers=2, progress=False, plots=False)
    assert res.complete and sorted(res.chunks_run) == list(range(5))
    assert pairs(res.rows) == sorted(PAIRS)
    assert st.deterministic(st.load_table(res.files["table"])) == st.deterministic(baseline.rows)
    assert res.summary["variants"] == json.loads(Path(baseline.files["summary"]).read_text())["variants"]


def _die_once(spec, chunk, progress=None):
    """A chunk task whose worker process dies the first time it runs chunk 2."""
    marker = Path(os.environ["AFM_TEST_DIE_MARKER"])
    if chunk == 2 and not marker.exists():
        marker.write_text(str(os.getpid()))
        os._exit(1)  # the worker dies mid-task
    return _chunk(spec, chunk)


def _chunk(spec, chunk):
    from afm import studies

    rows = []
    for i in spec.chunk_range(chunk):
        rows.extend(studies.run_scenario(spec, i))
    return rows


@needs_dask
def test_dask_worker_death_is_retried(baseline, tmp_path, monkeypatch):
    import cloudpickle

    marker = tmp_path / "died"
    monkeypatch.setenv("AFM_TEST_DIE_MARKER", str(marker))
    cloudpickle.register_pickle_by_value(sys.modules[__name__])  # workers need not import this file
    try:
        monkeypatch.setattr(st, "run_chunk", _die_once)
        res = st.run_study(make_spec(), tmp_path / "die", workers=2, progress=False, plots=False)
    finally:
        cloudpickle.unregister_pickle_by_value(sys.modules[__name__])
    assert marker.exists()  # a worker did die
    assert res.complete and st.deterministic(res.rows) == st.deterministic(baseline.rows)


# --------------------------------------------------------------------------- one worker per device


@needs_dask
def test_two_cpu_device_workers_identical_table(tmp_path):
    """--devices cpu,cpu: two pinned workers give the one-process table (8 scenarios)."""
    spec = make_spec(scenarios=8)
    one = st.run_study(spec, tmp_path / "one", progress=False, plots=False)
    out = tmp_path / "devices"
    code = st.main(ARGS[:1] + ["8"] + ARGS[2:] + ["--devices", "cpu,cpu", "--no-plots", "-o", str(out)])
    assert code == 0
    table = st.load_table(out / "results.csv")
    assert len(table) == 16 and st.deterministic(table) == st.deterministic(one.rows)
    run = json.loads((out / "summary.json").read_text())["run"]
    assert run["devices"] == ["cpu", "cpu"] and run["complete"]
    assert [(w[0], w[1]) for w in run["workers_pinned"]] == [("0", "cpu"), ("1", "cpu")]
    assert len({w[2] for w in run["workers_pinned"]} | {os.getpid()}) == 3  # two worker processes
    assert sorted(run["chunk_devices"]) == ["0", "1", "2", "3"] and set(run["chunk_devices"].values()) == {"cpu"}
    # a resume with another device list of the same kind is accepted (nothing left to do)
    again = st.run_study(spec, out, progress=False, plots=False)
    assert again.chunks_run == () and st.deterministic(again.rows) == st.deterministic(one.rows)


@needs_dask
@pytest.mark.skipif("cuda:0" not in available_devices(), reason="no CUDA device")
def test_one_gpu_device_worker_identical_table(tmp_path):
    """--devices cuda:0: the pinned GPU worker gives the table of the one-process GPU run."""
    spec = make_spec(scenarios=6, device="cuda:0")
    one = st.run_study(spec, tmp_path / "one", progress=False, plots=False)
    res = st.run_study(spec, tmp_path / "worker", devices="cuda:0", progress=False, plots=False)
    assert res.complete and len(res.rows) == 12
    assert st.deterministic(res.rows) == st.deterministic(one.rows)
    run = json.loads((tmp_path / "worker" / "summary.json").read_text())["run"]
    assert run["devices"] == ["cuda:0"] and set(run["chunk_devices"].values()) == {"cuda:0"}
    assert run["workers_pinned"][0][2] != os.getpid()  # the chunks ran in the worker process


def test_devices_option_refusals(tmp_path, capsys):
    with pytest.raises(st.StudyError, match=r"devices: got 'cpu,gpu'; expected Warp device names"):
        st.resolve_devices("cpu,gpu")
    with pytest.raises(st.StudyError, match=r"devices present on this machine"):
        st.resolve_devices("cuda:7")
    with pytest.raises(ValueError, match="one of workers, scheduler and devices"):
        st.run_study(make_spec(), tmp_path / "a", workers=2, devices="cpu", progress=False)
    assert st.resolve_devices(["cpu", "cpu"]) == ["cpu", "cpu"]
    args = st.build_parser().parse_args(ARGS + ["-o", str(tmp_path), "--devices", "cuda:0,cuda:1"])
    assert st.spec_from_args(args).device == "cuda:0"
    if not any(d.startswith("cuda") for d in available_devices()):
        # the command names the option the user gave, not the spec's device drawn from it
        assert st.main(ARGS + ["-o", str(tmp_path / "all"), "--devices", "all"]) == 2
        assert "run option devices: got 'all'" in capsys.readouterr().err
    # a resume compares the device's kind only: cpu and cuda differ
    st.run_study(make_spec(scenarios=0), tmp_path / "k", progress=False, plots=False)
    mani = tmp_path / "k" / "manifest.json"
    data = json.loads(mani.read_text())
    data["spec"]["device"] = "cuda:1"
    mani.write_text(json.dumps(data))
    with pytest.raises(st.StudyError, match=r'device: "cuda" there, "cpu" here'):
        st.run_study(make_spec(scenarios=0), tmp_path / "k", progress=False, plots=False)
