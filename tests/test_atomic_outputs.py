"""Issue 28, items 1 and 2: a results folder or dataset file is whole (the complete old one
or the complete new one, never a mix) whatever stops the writer, and one writer at a time.

Each kill or signal is its own `mako` process."""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import mako_rs as mk
import numpy as np
import pytest
from mako_rs._atomic import output_lock

pytestmark = pytest.mark.slow  # every test kills, interrupts or races `mako` processes (make test-fast leaves them out)

MAKO = [sys.executable, "-m", "mako_rs"]
KILLS = 24  # per command: half at uniform moments of a run, half while it writes
RESULT_FILES = {"config.json", "episodes.csv", "episodes.json", "summary.csv", "trajectories.npz", "report.md"}


def eval_args(out: Path, seed: int, episodes: int = 1, steps: int = 20) -> list[str]:
    return [*MAKO, "eval", "cartpole", "--episodes", str(episodes), "--steps", str(steps), "--settings", "0.1,0.5",
            "--threads", "1", "--seed", str(seed), "--no-plots", "--no-progress", "--force", "--out", str(out)]


def dataset_args(out: Path, seed: int, windows: int = 20_000) -> list[str]:
    return [*MAKO, "dataset", "cartpole", "--out", str(out), "--tasks", "2", "--train-windows", str(windows),
            "--val-windows", "200", "--test-windows", "200", "--seed", str(seed)]


def run(args: list[str]) -> subprocess.CompletedProcess:
    return subprocess.run(args, check=False, capture_output=True, text=True, timeout=120)


def timed(args: list[str]) -> float:
    t0 = time.monotonic()
    r = run(args)
    assert r.returncode == 0, r.stderr
    return time.monotonic() - t0


def snapshot(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in folder.iterdir()}


def run_id(files: dict[str, bytes]) -> tuple[str, str]:
    """The run ids in config.json and report.md (they must agree)."""
    rid = json.loads(files["config.json"])["run_id"]
    line = [ln for ln in files["report.md"].decode().splitlines() if ln.startswith("Run id")]
    return rid, line[-1].split("`")[1] if line else ""


def _state(folder: Path, watched: Path) -> tuple:
    names = sorted(p.name for p in folder.iterdir() if not p.name.startswith(".mako-write-test"))
    try:
        return names, watched.stat().st_mtime_ns
    except FileNotFoundError:
        return names, None


def kill_at(args: list[str], delay: float, writing: Path | None = None) -> int:
    """SIGKILL after ``delay`` s; with ``writing`` (the file the old results' writer touched
    first) ``delay`` s after the writer began to write: a new entry beside the target (a
    staging folder or temporary file) or ``writing`` changed. Uniform delays over a whole
    run rarely land in the write, which takes a few milliseconds."""
    p = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    if writing is not None:
        folder = writing.parent if writing.parent.name != "R" else writing.parent.parent
        before = _state(folder, writing)
        deadline = time.monotonic() + 60
        while _state(folder, writing) == before and p.poll() is None and time.monotonic() < deadline:
            time.sleep(0.0005)
    time.sleep(delay)
    p.send_signal(signal.SIGKILL)
    return p.wait(timeout=60)


def visible(folder: Path) -> set[str]:
    return {p.name for p in folder.iterdir() if not p.name.startswith(".")}


def test_eval_killed_at_random_moments_leaves_the_old_or_the_new_results_whole(tmp_path):
    out = tmp_path / "R"
    typical = timed(eval_args(out, seed=1))
    old = snapshot(out)
    assert set(old) == RESULT_FILES and run_id(old)[0] == run_id(old)[1]
    rng = random.Random(28)
    outcomes = {"old": 0, "new": 0}
    for k in range(KILLS):
        seed = 2 + k % 2  # a new run differs from the last whole one in every file
        # every other kill while the results are written
        kill_at(eval_args(out, seed), rng.uniform(0, typical)) if k % 2 else \
            kill_at(eval_args(out, seed), rng.uniform(0, 0.25), writing=out / "config.json")
        now = snapshot(out)
        assert set(now) == RESULT_FILES, f"kill {k}: {sorted(now)}"
        rid = run_id(now)
        assert rid[0] == rid[1], f"kill {k}: config.json and report.md of different runs"
        same = {name for name in now if now[name] == old[name]}
        if same == set(now):
            outcomes["old"] += 1
        else:
            assert not same, f"kill {k}: {sorted(same)} are the old run's, the others a new one's"
            assert json.loads(now["config.json"])["config"]["seed"] == seed
            outcomes["new"] += 1
            old = now
        assert visible(tmp_path) == {"R"}, sorted(tmp_path.iterdir())  # leftovers are hidden
    print(f"typical run {typical:.2f} s; after the kills: {outcomes}")
    # the next run finishes, and removes what the killed ones left
    assert run(eval_args(out, seed=4)).returncode == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == [".R.lock", "R"]
    assert set(snapshot(out)) == RESULT_FILES


def test_dataset_killed_at_random_moments_leaves_the_old_or_the_new_file_whole(tmp_path):
    out = tmp_path / "same.npz"
    typical = timed(dataset_args(out, seed=1))
    old = out.read_bytes()
    rng = random.Random(2028)
    outcomes = {"old": 0, "new": 0}
    for k in range(KILLS):
        seed = 2 + k % 2
        # every other kill while the file is written
        kill_at(dataset_args(out, seed), rng.uniform(0, typical)) if k % 2 else \
            kill_at(dataset_args(out, seed), rng.uniform(0, 0.05), writing=out)
        now = out.read_bytes()
        d = mk.load_dataset(out)  # whole: every array loads (CRC checked)
        with np.load(out) as z:
            for key in z.files:
                z[key]
        if now == old:
            outcomes["old"] += 1
        else:
            assert json.loads(d["config"])["seed"] == seed, f"kill {k}"
            outcomes["new"] += 1
            old = now
        assert visible(tmp_path) == {"same.npz"}, sorted(tmp_path.iterdir())
    print(f"typical run {typical:.2f} s; after the kills: {outcomes}")
    assert run(dataset_args(out, seed=4)).returncode == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == [".same.npz.lock", "same.npz"]


def test_a_second_writer_is_refused_at_once_naming_the_holders_pid(tmp_path):
    out = tmp_path / "same.npz"
    with output_lock(out, "dataset"):
        t0 = time.monotonic()
        r = run(dataset_args(out, seed=1))
        assert r.returncode == 1, r.stderr
        assert f"PID {os.getpid()}" in r.stderr and "Traceback" not in r.stderr
        assert len(r.stderr.strip().splitlines()) == 1, r.stderr
        assert not out.exists()
        res = tmp_path / "R"
        r = run(eval_args(res, seed=1))
        assert r.returncode == 0, r.stderr  # another target: not held
        with output_lock(res, "results folder"):
            r = run(eval_args(res, seed=2))
            assert r.returncode == 1 and f"PID {os.getpid()}" in r.stderr, r.stderr
            assert len(r.stderr.strip().splitlines()) == 1, r.stderr
        print(f"refused in {time.monotonic() - t0:.2f} s")
    assert run(dataset_args(out, seed=1)).returncode == 0  # released


@pytest.mark.parametrize("kind", ["dataset", "eval"])
def test_two_writers_started_together_one_wins_the_output_is_whole(tmp_path, kind):
    if kind == "dataset":
        out = tmp_path / "same.npz"
        args = [dataset_args(out, seed=s, windows=300_000) for s in (1, 2)]
    else:
        out = tmp_path / "R"
        args = [eval_args(out, seed=s, episodes=3, steps=250) for s in (1, 2)]
    ps = [subprocess.Popen(a, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for a in args]
    res = [(p.wait(timeout=120), p.stderr.read()) for p in ps]
    codes = sorted(rc for rc, _ in res)
    if codes == [0, 0]:  # one finished before the other took the lock: both whole, in turn
        pytest.skip("the two writers did not overlap on this machine")
    assert codes == [0, 1], res
    loser = next(err for rc, err in res if rc == 1)
    assert "PID" in loser and "Traceback" not in loser and len(loser.strip().splitlines()) == 1, loser
    if kind == "dataset":
        mk.load_dataset(out)
        assert visible(tmp_path) == {"same.npz"}
    else:
        files = snapshot(out)
        assert set(files) == RESULT_FILES and run_id(files)[0] == run_id(files)[1]


def test_ctrl_c_keeps_the_old_results_whole_and_the_partial_ones_apart(tmp_path):
    import threading

    out = tmp_path / "R"
    assert run(eval_args(out, seed=1)).returncode == 0
    old = snapshot(out)
    args = [a for a in eval_args(out, seed=2, episodes=20, steps=500) if a != "--no-progress"]
    p = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    err: list[str] = []
    reader = threading.Thread(target=lambda: err.extend(iter(lambda: p.stderr.read(1), "")), daemon=True)
    reader.start()
    deadline = time.monotonic() + 120
    while "1/5 [" not in "".join(err):  # one run of five finished (the progress bar: five default methods)
        assert p.poll() is None and time.monotonic() < deadline, "".join(err)
        time.sleep(0.01)
    p.send_signal(signal.SIGINT)
    rc = p.wait(timeout=60)
    reader.join(timeout=10)
    text = "".join(err)
    assert rc == 130, text
    assert "Traceback" not in text and "interrupted" in text
    assert snapshot(out) == old  # the earlier run, byte for byte
    partial = [q for q in tmp_path.iterdir() if q.name.startswith("R.interrupted-")]
    assert len(partial) == 1, sorted(tmp_path.iterdir())
    q = partial[0]  # the finished runs' episodes, labelled, beside the old results
    assert "(interrupted)" in (q / "report.md").read_text() and str(q) in text
    assert json.loads((q / "config.json").read_text())["config"]["seed"] == 2
    assert json.loads((q / "episodes.json").read_text())
    assert sorted(q.name for q in tmp_path.iterdir() if q.name.startswith(".")) == [".R.lock"]  # no leftovers


# ------------------------------------------------------------------ the helper itself, in process


def _fill(folder: Path, tag: str) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    for name in ("config.json", "report.md"):
        (folder / name).write_text(tag)


@pytest.mark.parametrize("exchange", [True, False], ids=["renameat2", "two-renames"])
def test_staged_folder_replaces_whole_keeps_foreign_entries_and_survives_an_exception(tmp_path, monkeypatch, exchange):
    from mako_rs import _atomic
    from mako_rs.report import is_result_file

    if not exchange:
        monkeypatch.setattr(_atomic, "_exchange", lambda a, b: False)
    out = tmp_path / "R"
    _fill(out, "old")
    (out / "sweep").mkdir()  # another command's output in the same folder: kept
    (out / "sweep" / "cell.json").write_text("cell")
    with pytest.raises(RuntimeError), _atomic.output_lock(out), _atomic.staged_folder(out, is_result_file) as st:
        _fill(st, "new")
        raise RuntimeError("disk full")
    assert (out / "report.md").read_text() == "old" and (out / "sweep" / "cell.json").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == [".R.lock", "R"]
    with _atomic.output_lock(out), _atomic.staged_folder(out, is_result_file) as st:
        (st / "report.md").write_text("new")
    assert sorted(p.name for p in out.iterdir()) == ["report.md", "sweep"]  # the old config.json went with its run
    assert (out / "report.md").read_text() == "new" and (out / "sweep" / "cell.json").read_text() == "cell"
    assert sorted(p.name for p in tmp_path.iterdir()) == [".R.lock", "R"]


def test_leftovers_of_a_killed_swap_are_cleaned_and_nothing_of_the_users_is_lost(tmp_path):
    from mako_rs import _atomic
    from mako_rs.report import is_result_file

    out = tmp_path / "R"
    # killed between the two renames of the fallback swap: the target is missing, its old
    # folder aside; a staging folder holds the new files and a carried-over foreign entry
    _fill(tmp_path / ".R.old-abc", "old")
    _fill(tmp_path / ".R.staging-def", "new")
    (tmp_path / ".R.staging-def" / "notes.txt").write_text("mine")
    with _atomic.output_lock(out):
        _atomic.clean_leftovers(out, is_result_file)
    assert sorted(p.name for p in tmp_path.iterdir()) == [".R.lock", "R"]
    assert (out / "report.md").read_text() == "old" and (out / "notes.txt").read_text() == "mine"


def test_a_rerun_with_force_keeps_another_commands_subfolder(tmp_path):
    out = tmp_path / "R"
    assert run(eval_args(out, seed=1)).returncode == 0
    (out / "sweep").mkdir()
    (out / "sweep" / "report.md").write_text("a sweep's report")
    assert run(eval_args(out, seed=2)).returncode == 0
    assert (out / "sweep" / "report.md").read_text() == "a sweep's report"
    assert json.loads((out / "config.json").read_text())["config"]["seed"] == 2
