"""Outputs under faults and concurrency, the writers tests/test_atomic_outputs.py does not
cover: a sweep killed at random moments (every cell whole, the report whole or absent and
always its specification's), two sweeps on one --out (no cell on disk listed as not run),
the dataset lock of collect_dataset taken before any work, `mako tune --table` and the
training outputs (whole, one writer at a time).

Each kill is its own `mako` process; the lock holders are other processes (the lock is
reentrant within one)."""

from __future__ import annotations

import csv
import json
import os
import random
import re
import socket
import subprocess
import sys
import textwrap
from pathlib import Path

import mako_rs as mk
import numpy as np
import pytest
from mako_rs._atomic import OutputBusyError
from mako_rs.sweep import load_cell
from mako_rs.sweep.report import comparable
from mako_rs.sweep.store import CellStore
from test_atomic_outputs import MAKO, kill_at, run, timed, visible

pytestmark = pytest.mark.slow  # killed or concurrent `mako` and trainer processes (make test-fast leaves them out)

SWEEP_KILLS = 20
ALPHAS = [1.1, 1.5, 1.9, 1.98]
SWEEP_FILES = {"cells", "report.md", "sweep.csv", "sweep_cells.csv", "sweep_spec.json", "failed.json"}


def sweep_spec(path: Path, alphas: list[float], steps: int = 60) -> Path:
    path.write_text(textwrap.dedent(f"""\
        name = "soak"
        [eval]
        methods = ["mako_robust"]
        episodes = 1
        steps = {steps}
        settings = [[0.15, 0.75]]
        [grid]
        system = ["cartpole"]
        alpha = {alphas}
        """))
    return path


def sweep_args(spec: Path, out: Path) -> list[str]:
    return [*MAKO, "sweep", str(spec), "--out", str(out), "--workers", "1", "--no-progress", "--no-plots"]


def check_sweep(out: Path) -> tuple[int, int] | None:
    """Every cell folder intact; the report either absent or whole and of the specification
    beside it: (cells, finished) it states, which its tables and failed.json agree with."""
    assert visible(out) <= SWEEP_FILES, sorted(visible(out))
    spec_cells = {c["name"] for c in json.loads((out / "sweep_spec.json").read_text())["cells"]}
    for d in (out / "cells").iterdir():
        if not d.name.startswith("."):
            load_cell(d)  # SweepFileError for anything missing, truncated or altered
    if not (out / "report.md").exists():
        return None
    m = re.search(r"^(\d+) cells, (\d+) finished", (out / "report.md").read_text(), re.MULTILINE)
    assert m, (out / "report.md").read_text()
    n, k = int(m[1]), int(m[2])
    assert n == len(spec_cells), "the report is of another specification than sweep_spec.json"

    def cells_of(name: str) -> set[str]:
        if not (out / name).exists():
            return set()
        with open(out / name, newline="") as f:
            return {row["cell"] for row in csv.DictReader(f)}

    tabled = cells_of("sweep.csv")
    assert len(tabled) == k and tabled <= spec_cells and cells_of("sweep_cells.csv") == tabled
    failed = json.loads((out / "failed.json").read_text()) if (out / "failed.json").exists() else []
    names = {f["name"] for f in failed}
    assert len(failed) == n - k and not names & tabled and names <= spec_cells, (failed, tabled)
    return n, k


def test_a_sweep_killed_at_random_moments_leaves_whole_cells_and_a_whole_report(tmp_path):
    out = tmp_path / "S"
    spec = tmp_path / "spec.toml"
    sweep_spec(spec, ALPHAS)
    full = timed(sweep_args(spec, out))  # every cell to run
    reference = comparable(out)
    assert check_sweep(out) == (4, 4) and len(reference) == 4
    cell_of = {load_cell(d)[0]["values"]["alpha"]: d.name for d in (out / "cells").iterdir()}
    assert sorted(cell_of) == ALPHAS, cell_of
    # no cell to run: start-up and the report (the faster of two: a delay sized on a slow
    # run lets the next one finish before its kill)
    overhead = min(timed(sweep_args(spec, out)) for _ in range(2))
    per_cell = max(full - overhead, 0.0) / len(ALPHAS)
    rng = random.Random(2812)
    kills, outcomes = 0, {"absent": 0, "old": 0, "new": 0, "finished": 0}
    for k in range(4 * SWEEP_KILLS):
        if kills >= SWEEP_KILLS:
            break
        alphas = sorted(rng.sample(ALPHAS, rng.randint(2, 4)))  # another grid: another report
        sweep_spec(spec, alphas)
        for d in (out / "cells").iterdir():  # and some cells to run again
            if not d.name.startswith(".") and rng.random() < 0.5:
                for f in d.iterdir():
                    f.unlink()
                d.rmdir()
        before = check_sweep(out)
        # how long this run takes: the cells it has to run (a run with most cells on disk is
        # short, and a delay sized on the full run would miss it; the machine's load varies)
        typical = overhead + per_cell * sum(not (out / "cells" / cell_of[a]).exists() for a in alphas)
        # half at uniform moments of a run, half late in it (the cells and the report)
        delay = rng.uniform(0, typical) if k % 2 else rng.uniform(0.5 * typical, 0.95 * typical)
        rc = kill_at(sweep_args(spec, out), delay)
        kills += rc == -9
        now = check_sweep(out)
        if rc != -9:
            assert rc == 0 and now == (len(alphas), len(alphas)), (rc, now)
            outcomes["finished"] += 1
        else:
            outcomes["absent" if now is None else "old" if now == before else "new"] += 1
    print(f"sweep {full:.2f} s, start-up and report {overhead:.2f} s; {kills} kills: {outcomes}")
    assert kills >= SWEEP_KILLS, outcomes
    # the next run finishes everything, the same episodes, and removes the killed writers' leftovers
    sweep_spec(spec, ALPHAS)
    r = run(sweep_args(spec, out))
    assert r.returncode == 0, r.stderr
    assert check_sweep(out) == (4, 4) and not (out / "failed.json").exists()
    assert comparable(out) == reference
    assert not [p.name for p in (out / "cells").iterdir() if p.name.startswith(".tmp-")]
    assert not [p.name for p in out.iterdir() if ".tmp" in p.name]  # the report's files' too


def test_two_sweeps_on_one_out_both_finish_and_the_report_lists_every_cell(tmp_path):
    out = tmp_path / "S"
    spec = sweep_spec(tmp_path / "spec.toml", [1.1, 1.3, 1.5, 1.7, 1.9, 1.98], steps=150)
    ps = [subprocess.Popen(sweep_args(spec, out), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
          for _ in range(2)]
    res = [(p.wait(timeout=300), p.stdout.read(), p.stderr.read()) for p in ps]
    assert [rc for rc, _, _ in res] == [0, 0], res
    assert check_sweep(out) == (6, 6) and not (out / "failed.json").exists()
    ran = [int(re.search(r"\((\d+) run now", o)[1]) for _, o, _ in res]
    print(f"cells run by each sweep: {ran}")  # overlapping runs share the cells
    assert sum(ran) >= 6


def test_a_cell_another_writer_finished_is_not_listed_as_not_run(tmp_path, monkeypatch):
    # What a second sweep on the same --out does: it writes a cell first, so this run's
    # write finds it there (write() returns False) and the cell is not this run's.
    spec = {"name": "shared", "eval": {"methods": ["mako_robust"], "episodes": 1, "steps": 20,
                                       "settings": [[0.15, 0.75]]},
            "grid": {"system": ["cartpole"], "alpha": [1.5, 1.9]}}
    write = CellStore.write

    def written_by_another(self, cell, ev, info):
        write(self, cell, ev, info)
        return False

    monkeypatch.setattr(CellStore, "write", written_by_another)
    res = mk.sweep(spec, out=tmp_path / "S", progress=False, plots=False)
    assert res["ran"] == 0 and res["unfinished"] == {} and res["failed"] == {}
    assert not (tmp_path / "S" / "failed.json").exists()
    assert check_sweep(tmp_path / "S") == (2, 2)


def test_the_cell_store_removes_only_the_leftovers_of_writers_that_are_gone(tmp_path):
    cells = tmp_path / "S" / "cells"
    cells.mkdir(parents=True)
    gone = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True,
                          check=True).stdout.strip()
    host = socket.gethostname()
    live = cells / f".tmp-cartpole-mako_robust-0123456789ab.{os.getpid()}@{host}"
    dead = cells / f".tmp-cartpole-mako_robust-0123456789ab.{gone}@{host}"
    elsewhere = cells / f".tmp-cartpole-mako_robust-0123456789ab.{gone}@not-{host}"
    for d in (live, dead, elsewhere):
        d.mkdir()
        (d / "episodes.json").write_text("[]")
    CellStore(tmp_path / "S")
    assert live.is_dir() and elsewhere.is_dir() and not dead.exists()


# ------------------------------------------------------------------ one writer, before any work

HOLD = """
import sys
from mako_rs._atomic import output_lock
with output_lock(sys.argv[1], "test"):
    print("held", flush=True)
    sys.stdin.read()
"""


class held:
    """The output lock of ``target`` held by another process."""

    def __init__(self, target: Path) -> None:
        self.target = target

    def __enter__(self) -> int:
        self.p = subprocess.Popen([sys.executable, "-c", HOLD, str(self.target)], stdin=subprocess.PIPE,
                                  stdout=subprocess.PIPE, text=True)
        assert self.p.stdout.readline().strip() == "held"
        return self.p.pid

    def __exit__(self, *exc: object) -> None:
        self.p.stdin.close()
        self.p.wait(timeout=30)


TANK = mk.SystemSpec("tank", state_dim=1, input_dim=1, u_low=0.0, u_high=1.0, x_ref=0.5, q=1.0, r=0.01,
                     param_names=["a"])


def test_collect_dataset_takes_the_lock_before_it_calls_the_plant(tmp_path):
    out = tmp_path / "tank.npz"
    calls = []

    def step(x, u, theta, rng):
        calls.append(1)
        return x + 0.1 * (u - theta[0] * np.sqrt(np.maximum(x, 0.0)))

    def reset(theta, rng):
        return rng.uniform(0.2, 0.8, size=1)

    kw = {"train_windows": 200, "val_windows": 20, "test_windows": 20, "progress": False}
    with held(out) as pid:
        with pytest.raises(OutputBusyError, match=f"PID {pid}") as e:
            mk.collect_dataset(TANK, step, reset, [[0.4], [0.6]], out, **kw)
        assert "\n" not in str(e.value)
        assert calls == [] and not out.exists()  # refused before the probe call and the collection
        with pytest.raises(OutputBusyError):
            mk.collect_from_env(mk.system_spec("grn"), _NeverStepped(), [[4.0, 4.0]], out,
                                reset_options=lambda th: {"params": th}, episode_len=50, **kw)
    d = mk.collect_dataset(TANK, step, reset, [[0.4], [0.6]], out, **kw)  # released
    assert calls and mk.load_dataset(out)["task_params"].shape == d["task_params"].shape == (2, 1)


class _NeverStepped:
    def reset(self, **kw):
        raise AssertionError("the environment was used although the output is busy")

    step = reset


# ------------------------------------------------------------------ mako tune --table

def _tune_case(tmp_path: Path) -> tuple[Path, Path]:
    from test_tuning import _scalar_model, toy_plant_file

    return Path(_scalar_model(tmp_path).path), toy_plant_file(tmp_path)


def test_mako_tune_table_is_written_whole_and_a_busy_table_is_refused_before_work(tmp_path):
    model, plant = _tune_case(tmp_path)
    table = tmp_path / "out" / "table.md"
    args = [*MAKO, "tune", str(model), "--plant", str(plant), "--episodes", "1", "--steps", "20", "--no-progress",
            "--no-write", "--table", str(table)]
    with held(table) as pid:
        r = run(args)
        assert r.returncode == 1, r.stderr
        assert f"PID {pid}" in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
        assert r.stdout == "" and not table.exists()  # nothing tuned, nothing written
    before = model.read_bytes()
    with held(model) as pid:  # the model file the tuning is recorded in
        r = run([a for a in args if a != "--no-write"])
        assert r.returncode == 1 and f"PID {pid}" in r.stderr, r.stderr
        assert model.read_bytes() == before
    r = run(args)
    assert r.returncode == 0, r.stderr
    assert table.read_text().startswith("| law |") and table.read_text() in r.stdout + "\n"
    assert visible(table.parent) == {"table.md"}  # no temporary file left beside it
    r = run([*args[:-1], str(table.parent)])
    assert r.returncode == 2 and "is a directory" in r.stderr, r.stderr


# ------------------------------------------------------------------ training outputs

def _trained(tmp_path: Path):
    mt = pytest.importorskip("mako_train")

    data = tmp_path / "cartpole.npz"
    mk.generate_dataset("cartpole", data, num_tasks=2, train_windows=64, val_windows=16, test_windows=16,
                        progress=False)
    cfg = mt.override(mt.preset("cartpole", "tiny", kind="mako"), {"epochs": 1, "progress": False, "log_every": 0})
    return mt, data, mt.train(cfg, mt.MakoDataset.load(data))


def test_training_outputs_are_replaced_together_and_one_trainer_writes_them(tmp_path, monkeypatch):
    mt, data, res = _trained(tmp_path)
    out = tmp_path / "models"
    paths = mt.export_all(res, out, "grn_mako")  # any stem: the files of one export
    old = {k: p.read_bytes() for k, p in paths.items()}
    assert visible(out) == {"grn_mako.safetensors", "grn_mako.json", "grn_mako.png"}
    # an export that fails part-way (here: writing the model) replaces none of the files
    from mako_train import export

    def broken(*a, **k):
        raise OSError(28, "No space left on device")

    res.history["val_pred"][-1] *= 2  # the new record and curves would differ from the old
    monkeypatch.setattr(export, "save_file", broken)
    with pytest.raises(OSError, match="No space"):
        mt.export_all(res, out, "grn_mako")
    assert {k: p.read_bytes() for k, p in paths.items()} == old
    assert visible(out) == {p.name for p in paths.values()}
    assert not [p for p in out.iterdir() if ".tmp-" in p.name]
    monkeypatch.undo()
    # a second mako-train on the same OUT/STEM fails at once, one line naming the holder
    with held(out / "grn_mako") as pid:
        r = subprocess.run([sys.executable, "-m", "mako_train", "--data", str(data), "--out", str(out),
                            "--preset", "tiny", "--epochs", "1", "--quiet", "--tune", "none", "--stem", "grn_mako"],
                           capture_output=True, text=True, timeout=300, check=False)
        assert r.returncode == 1, r.stderr
        assert f"PID {pid}" in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
        assert {k: p.read_bytes() for k, p in paths.items()} == old
