"""`mako sweep` on the local backend: the specification is checked before any work, cells
are written atomically and once, a rerun does only what is missing (a failed cell, a damaged
cell folder, an engine change), results do not depend on the number of workers, and
training seeds are scheduled before the cells that use them. Ctrl-C: tests/test_interrupt.py."""

from __future__ import annotations

import csv
import json
import os
import shutil
import subprocess
import sys
import textwrap
import warnings
from pathlib import Path

import mako_rs as mk
import numpy as np
import pytest
from mako_rs.exceptions import MakoError
from mako_rs.sweep import SweepFileError, SweepSpecError, load_cell, plan
from mako_rs.sweep import sweep as run_sweep
from mako_rs.sweep.report import TIMING_COLUMNS
from mako_rs.sweep.report import comparable as episodes_of

# Two systems × 2 α × 2 ε_w (MAKO-Robust) + MAKO at each α: 12 small cells.
SMALL = {
    "name": "small",
    "eval": {"methods": ["mako_robust"], "episodes": 1, "steps": 40},
    "grid": {"system": ["grn", "reactor_separator"], "alpha": [1.1, 1.9], "eps_w": [1e-6, 1e-2]},
    "points": [{"method": "mako", "eps_w": 1e-6}],
}


def small(**changes) -> dict:
    d = json.loads(json.dumps(SMALL))
    d.update(changes)
    return d


@pytest.mark.slow
def test_sweep_writes_every_cell_once_and_a_rerun_skips_them(tmp_path):
    out = tmp_path / "s"
    res = run_sweep(small(), out, workers=2, progress=False, plots=False)
    assert res["cells"] == 12 and res["ran"] == 12 and not res["unfinished"]
    rows = list(csv.DictReader((out / "sweep.csv").open()))
    # 12 cells × 10 settings × 1 episode, each (cell, method, setting, episode) once
    keys = [(r["cell"], r["method"], r["setting"], r["episode"]) for r in rows]
    assert len(keys) == 120 == len(set(keys))
    assert {r["alpha"] for r in rows} == {"1.1", "1.9"}
    spec = json.loads((out / "sweep_spec.json").read_text())
    assert len(spec["cells"]) == 12 and spec["spec"]["grid"]["alpha"] == [1.1, 1.9]
    again = run_sweep(small(), out, progress=False, plots=False)
    assert again["ran"] == 0 and again["skipped"] == 12
    # one cell lost: only it runs again, and gives the same episodes
    before = episodes_of(out)
    victim = sorted((out / "cells").iterdir())[3]
    shutil.rmtree(victim)
    third = run_sweep(small(), out, progress=False, plots=False)
    assert third["ran"] == 1 and episodes_of(out) == before


def test_points_cross_the_grid_and_per_system_lists_replace_it():
    d = small(points=[{"method": "mako", "eps_w": 1e-6}, {"method": "mako", "eps_w": 1e-6}])
    d["grid"]["reactor_separator"] = {"eps_w": [1e-8, 1e-3, 1e-2]}
    _spec, cells, jobs = plan(d)
    robust = [c for c in cells if c.config["methods"] == ["mako_robust"]]
    assert len(robust) == 2 * 2 + 2 * 3 and not jobs
    assert {c.values["eps_w"] for c in robust if c.config["system"] == "reactor_separator"} == {1e-8, 1e-3, 1e-2}
    assert len([c for c in cells if c.config["methods"] == ["mako"]]) == 4  # the point twice: once
    assert all(c.config["controller"]["alpha"] == c.values["alpha"] for c in cells)
    # a cell's id depends on its config and the model's bytes, not on how it was spelled
    again = plan(small(grid={"system": ["grn", "reactor_separator"], "alpha": [1.1, 1.9],
                             "controller.eps_w": [1e-6, 1e-2]}))[1]
    assert {c.id for c in again} == {c.id for c in plan(small())[1]}


@pytest.mark.parametrize("change, message", [
    ({"grdi": {}}, "unknown section"),
    ({"grid": {"system": ["grn"], "alpah": [1.1]}}, "unknown key 'alpah'"),
    ({"grid": {"system": ["grn", "pendulum"]}}, "unknown system 'pendulum'"),
    ({"grid": {"system": ["grn"], "alpha": []}}, "empty list"),
    ({"grid": {"system": ["grn"], "alpha": 1.1}}, "expected a list"),
    ({"grid": {"system": ["grn"], "alpha": [1.1, 3.0]}}, "alpha = 3"),
    ({"grid": {"system": ["grn"], "eps_w": ["big"]}}, "eps_w"),
    ({"grid": {"system": ["grn"], "method": ["mako", "makoo"]}}, "unknown method"),
    ({"grid": {"system": ["grn"], "train_seed": [0, 7]}}, "model file(s) missing"),
    ({"grid": {"system": ["grn"], "episodes": [0]}}, "episodes must be an integer >= 1, got 0"),
    ({"grid": {"system": ["grn"], "settings": [[]]}}, "settings must hold at least one setting"),
    ({"grid": {"system": ["grn"]}, "eval": {"threads": 2}}, "threads"),
    ({"grid": {"system": ["grn"]}, "eval": {"episodez": 2}}, "unknown field 'episodez'"),
    ({"grid": {"alpha": [1.1]}, "eval": {}}, "no system"),
    ({"grid": {"system": ["grn"]}, "train": {"preset": "huge"}}, "unknown preset"),
])
def test_a_bad_spec_is_refused_before_any_work(tmp_path, change, message):
    out = tmp_path / "never"
    with pytest.raises(SweepSpecError) as e:
        run_sweep({**small(), **change}, out, progress=False)
    assert message in str(e.value)
    assert isinstance(e.value, MakoError) and not out.exists()


@pytest.mark.slow
def test_cli_bad_toml_and_unknown_key_exit_2(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[grid]\nalpha = [1.1,\n")
    unknown = tmp_path / "unknown.toml"
    unknown.write_text('[eval]\nsystem = "grn"\n[grid]\nhorizn = [8, 16]\n')
    for f, msg in ((bad, "not a valid TOML file"), (unknown, "unknown key 'horizn'")):
        p = subprocess.run([sys.executable, "-m", "mako_rs", "sweep", str(f), "--out", str(tmp_path / "o")],
                           check=False, capture_output=True, text=True)
        assert p.returncode == 2 and msg in p.stderr and "Traceback" not in p.stderr


@pytest.mark.slow
def test_results_do_not_depend_on_the_number_of_workers(tmp_path):
    d = small(grid={"system": ["grn"], "alpha": [1.1, 1.9]}, points=[])
    run_sweep(d, tmp_path / "one", workers=1, progress=False, plots=False)
    run_sweep(d, tmp_path / "two", workers=2, progress=False, plots=False)
    a, b = episodes_of(tmp_path / "one"), episodes_of(tmp_path / "two")
    assert a == b and len(a) == 2
    # and the cell is the harness's own evaluation of that config
    from mako_rs.evaluation import config_from_dict, episode_rows, evaluate

    name = min(a)
    cfg = json.loads((tmp_path / "one" / "cells" / name / "cell.json").read_text())["config"]
    ev = evaluate(config_from_dict(cfg), progress=False)
    assert [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in episode_rows(ev)] == a[name][:-1]


@pytest.mark.slow
def test_a_damaged_cell_is_detected_and_run_again(tmp_path):
    d = small(grid={"system": ["grn"], "alpha": [1.1]}, points=[])
    out = tmp_path / "s"
    run_sweep(d, out, progress=False, plots=False)
    cell = next(p for p in (out / "cells").iterdir())
    good = episodes_of(out)
    load_cell(cell)
    for name in ("cell.json", "episodes.json", "trajectories.npz"):
        data = (cell / name).read_bytes()
        rng = np.random.default_rng(0)
        for cut in sorted({0, 1, len(data) // 2, len(data) - 1, *rng.integers(0, len(data), 6).tolist()}):
            (cell / name).write_bytes(data[:cut])
            with pytest.raises(SweepFileError):
                load_cell(cell)
        for pos in rng.integers(0, len(data), 8).tolist():
            flipped = bytearray(data)
            flipped[pos] ^= 1 << int(rng.integers(0, 8))
            (cell / name).write_bytes(bytes(flipped))
            with pytest.raises(SweepFileError):
                load_cell(cell)
        (cell / name).write_bytes(data)
    (cell / "episodes.json").write_text("[]")
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        res = run_sweep(d, out, progress=False, plots=False)
    assert res["ran"] == 1 and any("checksum mismatch" in str(x.message) for x in w)
    assert episodes_of(out) == good


@pytest.mark.slow
def test_a_failing_cell_is_listed_and_retried_by_a_rerun(tmp_path, monkeypatch):
    from mako_rs.sweep import backends

    d = small(grid={"system": ["grn"], "alpha": [1.1, 1.5, 1.9]}, points=[])
    real = backends.run_cell

    def flaky(config, loaded, threads=1, cancel=None):
        if config["controller"]["alpha"] == 1.5:
            raise mk.exceptions.SolverError("injected failure")
        return real(config, loaded, threads, cancel)

    monkeypatch.setattr(backends, "run_cell", flaky)
    out = tmp_path / "s"
    res = run_sweep(d, out, progress=False, plots=False)
    assert res["ran"] == 2 and len(res["failed"]) == 1
    listed = json.loads((out / "failed.json").read_text())
    assert [f["values"]["alpha"] for f in listed] == [1.5] and "injected failure" in listed[0]["error"]
    assert "Failed cells" in (out / "report.md").read_text()
    monkeypatch.setattr(backends, "run_cell", real)
    res = run_sweep(d, out, progress=False, plots=False)
    assert res["ran"] == 1 and not res["failed"] and not (out / "failed.json").exists()
    assert len(episodes_of(out)) == 3


@pytest.mark.slow
def test_an_engine_change_is_a_new_cell_and_runs_again(tmp_path, monkeypatch):
    import hashlib

    from mako_rs import _core
    from mako_rs.sweep import identity

    real = identity.engine_fingerprint()
    assert real == {"version": _core.__version__, "kernel": _core.kernel_path(),
                    "build": hashlib.sha256(Path(_core.__file__).read_bytes()).hexdigest()}
    d = small(grid={"system": ["grn"], "alpha": [1.1]}, points=[])
    out = tmp_path / "s"
    assert run_sweep(d, out, progress=False, plots=False)["ran"] == 1
    [cell] = plan(d)[1]
    assert load_cell(out / "cells" / cell.name)[0]["engine"] == real
    other_kernel = "portable" if real["kernel"] == "avx2_fma" else "avx2_fma"
    for change in ({"version": real["version"] + ".post1"}, {"build": "0" * 64}, {"kernel": other_kernel}):
        monkeypatch.setattr(identity, "engine_fingerprint", lambda change=change: {**real, **change})
        [new] = plan(d)[1]
        assert new.id != cell.id and new.engine != real, change
    # the stale cell is not served: the cell runs again under its new id, beside the old one
    res = run_sweep(d, out, progress=False, plots=False)
    assert res["ran"] == 1 and res["skipped"] == 0
    assert len([c for c in (out / "cells").iterdir() if not c.name.startswith(".")]) == 2
    monkeypatch.undo()
    assert run_sweep(d, out, progress=False, plots=False)["ran"] == 0


@pytest.mark.slow
def test_the_kernel_path_in_the_fingerprint_is_the_one_the_core_uses():
    code = "from mako_rs.sweep import engine_fingerprint; print(engine_fingerprint()['kernel'])"
    env = {**os.environ, "MAKO_NO_SIMD": "1"}
    p = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert p.stdout.strip() == "portable"


def test_io_problems_are_mako_io_errors_naming_the_path(tmp_path):
    with pytest.raises(mk.exceptions.MakoIOError, match="nosuch.toml"):
        run_sweep(tmp_path / "nosuch.toml", tmp_path / "o", progress=False)
    (tmp_path / "ro").mkdir()
    (tmp_path / "ro").chmod(0o500)
    if not os.access(tmp_path / "ro", os.W_OK):  # root can write anywhere
        with pytest.raises(mk.exceptions.MakoIOError, match="ro") as e:
            run_sweep(small(grid={"system": ["grn"], "alpha": [1.1]}, points=[]), tmp_path / "ro" / "s",
                      progress=False, plots=False)
        assert isinstance(e.value, OSError) and isinstance(e.value, MakoError)


STUB_TRAIN = textwrap.dedent("""
    # A stand-in for mako-train: checks its arguments, writes the shipped model with its
    # seed in the metadata (one file per seed), counts runs.
    import argparse, sys
    from pathlib import Path
    import mako_rs as mk
    counter = sys.argv[1]
    ap = argparse.ArgumentParser()
    ap.add_argument("system"); ap.add_argument("--kind"); ap.add_argument("--data"); ap.add_argument("--out")
    ap.add_argument("--stem"); ap.add_argument("--preset"); ap.add_argument("--seed", type=int)
    ap.add_argument("--quiet", action="store_true")
    a = ap.parse_args(sys.argv[2:])
    assert Path(a.data).read_bytes() == b"dataset bytes", a.data
    from safetensors import safe_open
    from safetensors.numpy import load_file, save_file
    src = str(mk.pretrained_path(a.system, a.kind))
    with safe_open(src, "np") as f:
        meta = {**f.metadata(), "seed": str(a.seed)}
    save_file(load_file(src), str(Path(a.out) / f"{a.stem}.safetensors"), metadata=meta)
    (Path(a.out) / f"{a.stem}.json").write_text("{}")
    with open(counter, "a") as f:
        f.write(f"{a.system} {a.kind} {a.seed} {a.preset}\\n")
""")


def stub_spec(tmp_path: Path) -> dict:
    (tmp_path / "stub_train.py").write_text(STUB_TRAIN)
    (tmp_path / "grn.npz").write_bytes(b"dataset bytes")
    return {
        "name": "train",
        "eval": {"system": "grn", "methods": ["mako"], "episodes": 1, "steps": 30, "settings": [[5.0, 5.0]]},
        "grid": {"train_seed": [1, 2]},
        "models": {"mako": str(tmp_path / "models" / "seed{train_seed}" / "{system}_{kind}.safetensors")},
        "train": {"preset": "tiny", "data": str(tmp_path / "{system}.npz"),
                  "command": [sys.executable, str(tmp_path / "stub_train.py"), str(tmp_path / "runs.txt")]},
    }


@pytest.mark.slow
def test_training_seeds_are_trained_once_then_evaluated(tmp_path):
    d = stub_spec(tmp_path)
    res = run_sweep(d, tmp_path / "s", progress=False, plots=False)
    assert sorted((tmp_path / "runs.txt").read_text().splitlines()) == ["grn mako 1 tiny", "grn mako 2 tiny"]
    assert res["ran"] == 2
    for s in (1, 2):
        assert (tmp_path / "models" / f"seed{s}" / "grn_mako.safetensors").is_file()
        assert not list((tmp_path / "models" / f"seed{s}").glob(".tmp-*"))
    res = run_sweep(d, tmp_path / "s", progress=False, plots=False)
    assert res["ran"] == 0 and len((tmp_path / "runs.txt").read_text().splitlines()) == 2


def test_a_failing_training_run_stops_the_sweep_with_its_message(tmp_path):
    d = stub_spec(tmp_path)
    d["train"]["command"] = [sys.executable, "-c", "import sys; print('no GPU here', file=sys.stderr); sys.exit(3)"]
    with pytest.raises(MakoError, match="exited with 3.*no GPU here"):
        run_sweep(d, tmp_path / "s", progress=False, plots=False)


@pytest.mark.slow
def test_a_real_tiny_training_run_through_the_sweep(tmp_path):
    pytest.importorskip("mako_train", reason="the training package (./training) is not installed")
    d = stub_spec(tmp_path)
    mk.generate_dataset("grn", tmp_path / "grn.npz", num_tasks=2, train_windows=400, val_windows=100,
                        test_windows=100, seed=0, progress=False)
    d["grid"] = {"train_seed": [3]}
    d["train"] = {"preset": "tiny", "data": str(tmp_path / "{system}.npz")}
    res = run_sweep(d, tmp_path / "s", progress=False, plots=False)
    model = mk.KoopmanModel.load(tmp_path / "models" / "seed3" / "grn_mako.safetensors")
    assert model.system == "grn" and int(model.metadata["seed"]) == 3 and res["ran"] == 1


def test_training_tasks_ask_for_a_gpu_when_the_cluster_has_one():
    from mako_rs.sweep.spec import TrainSpec
    from mako_rs.sweep.train import resources

    assert resources(TrainSpec(), {"CPU": 16.0, "GPU": 4.0}) == (1, 1.0)
    assert resources(TrainSpec(), {"CPU": 2.0}) == (2, 0.0)
    assert resources(TrainSpec(), {"CPU": 1.0}) == (1, 0.0)
    assert resources(TrainSpec(gpus=0.5), {"CPU": 8.0, "GPU": 1.0}) == (1, 0.5)
    assert resources(TrainSpec(gpus=0), {"CPU": 8.0, "GPU": 1.0}) == (2, 0.0)
