"""`mako sweep --backend ray` on a local Ray instance with 2 CPUs: the same episodes as the
local backend (bit for bit, timing columns aside), a worker killed mid-sweep costs a retry
and nothing else (every cell once), and training runs go through Ray too."""

from __future__ import annotations

import csv
import glob
import json
import os
import signal
import threading
import time

import pytest

ray = pytest.importorskip("ray", reason="Ray is not installed (pip install 'mako-rs[ray]'; "
                          "requirements-dev.txt installs it for the test suite)")

from mako_rs.sweep import sweep as run_sweep
from mako_rs.sweep.report import comparable as episodes_of
from test_sweep import small, stub_spec

pytestmark = pytest.mark.slow  # a local Ray cluster (make test-fast leaves them out)


@pytest.fixture(scope="module")
def local_ray():
    """One local Ray for the module (start-up takes seconds): 2 CPUs, no dashboard, a
    small object store."""
    if ray.is_initialized():
        ray.shutdown()
    ray.init(num_cpus=2, include_dashboard=False, object_store_memory=150 << 20, log_to_driver=False,
             logging_level="warning")
    yield ray
    ray.shutdown()


def test_ray_gives_the_episodes_of_the_local_backend(tmp_path, local_ray):
    d = small()
    local = run_sweep(d, tmp_path / "local", backend="local", workers=2, progress=False, plots=False)
    on_ray = run_sweep(d, tmp_path / "ray", backend="ray", progress=False, plots=False)
    assert local["ran"] == on_ray["ran"] == 12 and not on_ray["unfinished"]
    a, b = episodes_of(tmp_path / "local"), episodes_of(tmp_path / "ray")
    assert list(a) == list(b) and a == b
    ran_on = {json.loads((tmp_path / "ray" / "cells" / n / "cell.json").read_text())["ran_on"]
              for n in b}
    assert all(":" in w and w.split(":")[1] != str(os.getpid()) for w in ran_on)  # in Ray workers


def _ray_cell_workers() -> dict[int, str]:
    """Processes of this machine that are running a sweep cell (Ray titles a busy worker
    ray::FUNCTION)."""
    out = {}
    for f in glob.glob("/proc/[0-9]*/cmdline"):
        try:
            with open(f, "rb") as fh:
                title = fh.read().split(b"\0")[0].decode(errors="replace")
        except OSError:
            continue
        if title.startswith("ray::_ray_cell"):
            out[int(f.split("/")[2])] = title
    return out


@pytest.mark.skipif(not os.path.isdir("/proc"), reason="finds the Ray worker through /proc (Linux)")
def test_a_worker_killed_mid_sweep_costs_a_retry_and_every_cell_lands_once(tmp_path, local_ray):
    out = tmp_path / "s"
    d = {"name": "kill", "eval": {"system": "reactor_separator", "methods": ["mako_robust"], "episodes": 2,
                                  "steps": 250},
         "grid": {"alpha": [1.1, 1.3, 1.5, 1.7, 1.9]}}
    killed: list[int] = []
    stop = threading.Event()

    def killer() -> None:
        # Kill a worker that has been busy with a cell for 0.3 s, once a first cell is in.
        first_seen: dict[int, float] = {}
        while not stop.is_set() and not killed:
            done = [c for c in (out / "cells").glob("*") if not c.name.startswith(".")] if out.exists() else []
            for pid in _ray_cell_workers():
                first_seen.setdefault(pid, time.time())
                if done and time.time() - first_seen[pid] > 0.3:
                    os.kill(pid, signal.SIGKILL)
                    killed.append(pid)
                    break
            time.sleep(0.02)

    t = threading.Thread(target=killer, daemon=True)
    t.start()
    try:
        res = run_sweep(d, out, backend="ray", progress=False, plots=False)
    finally:
        stop.set()
        t.join(5)
    assert killed, "no busy Ray worker was found to kill"
    assert res["lost"] >= 1 and max(res["attempts"].values()) == 2
    assert res["ran"] == 5 and not res["unfinished"] and not (out / "failed.json").exists()
    rows = list(csv.DictReader((out / "sweep.csv").open()))
    keys = [(r["cell"], r["setting"], r["episode"]) for r in rows]
    assert len(keys) == len(set(keys)) == 5 * 10 * 2
    # and the retried cell's episodes are those the local backend gives
    local = run_sweep(d, tmp_path / "local", progress=False, plots=False)
    assert local["ran"] == 5 and episodes_of(tmp_path / "local") == episodes_of(out)


def test_training_runs_are_ray_tasks(tmp_path, local_ray):
    d = stub_spec(tmp_path)
    res = run_sweep(d, tmp_path / "s", backend="ray", progress=False, plots=False)
    assert sorted((tmp_path / "runs.txt").read_text().splitlines()) == ["grn mako 1 tiny", "grn mako 2 tiny"]
    assert res["ran"] == 2
    for s in (1, 2):
        assert (tmp_path / "models" / f"seed{s}" / "grn_mako.safetensors").is_file()
