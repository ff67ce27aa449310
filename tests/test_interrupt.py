"""Ctrl-C stops long Rust calls (KeyboardInterrupt raised from inside the call); `mako eval
all` and `mako sweep` exit 130 on SIGINT with their finished work on disk and the rest not
run; a dataset that cannot fit in memory is refused before anything is allocated.

No test measures a duration: each waits for an event (a line the child prints, a progress
bar, a finished cell) and then checks what was done; the timeouts only tell a stop from a
hang (the work left would run for hours, or minutes). pytest -s shows how long each stop
took."""

import json
import re
import signal
import subprocess
import sys
import textwrap
import threading
import time

import mako_rs as mk
import pytest
from mako_rs import exceptions as ex

pytestmark = pytest.mark.slow  # SIGINT to `mako` processes and long Rust calls (make test-fast leaves them out)

# The child says when it is inside the Rust function (a profile hook sees the call of the
# built-in; a thread waits until the hook has returned to the caller, which then is in the call,
# the GIL released) and whether the KeyboardInterrupt came out of that call, not from Python
# code before it.
WATCH = textwrap.dedent("""
    import sys, threading, time
    from mako_rs import _core

    _main = threading.main_thread().ident
    _called = threading.Event()

    def _watch(frame, event, arg):
        if arg is getattr(_core, RUST_CALL, None):
            if event == "c_call":
                _called.set()
            elif event == "c_exception":
                print("raised inside the call", flush=True)

    def _tell_when_inside():
        _called.wait()
        while sys._current_frames()[_main].f_code.co_name == "_watch":
            time.sleep(0.01)
        print("inside", flush=True)

    threading.Thread(target=_tell_when_inside, daemon=True).start()
    sys.setprofile(_watch)
""")
LONG_LOOP = textwrap.dedent("""
    import numpy as np, mako_rs as mk
    from mako_rs import _core
    m = mk.pretrained("reactor_separator"); cfg = mk.controller_config("reactor_separator")
    x0 = np.stack([_core.sample_initial_state("reactor_separator", i) for i in range(50)])
    jobs = [(np.array([300., 300.]), x0, len(x0), 100000, 0)]
    RUST_CALL = "run_batch"
    exec(WATCH)
    try:
        _core.run_batch("reactor_separator", (m._inner, cfg), jobs, threads=1)
    except KeyboardInterrupt:
        print("interrupted", flush=True)
""")
LONG_DATASET = textwrap.dedent("""
    import mako_rs as mk
    RUST_CALL = "generate_dataset"
    exec(WATCH)
    try:
        mk.generate_dataset("reactor_separator", None, train_windows=2_000_000, progress=False)
    except KeyboardInterrupt:
        print("interrupted", flush=True)
""")


@pytest.mark.parametrize("script", [LONG_LOOP, LONG_DATASET], ids=["closed_loop", "dataset"])
def test_ctrl_c_interrupts_long_calls(script):
    p = subprocess.Popen([sys.executable, "-c", f"WATCH = {WATCH!r}\n{script}"], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    guard = threading.Timer(300, p.kill)  # the work would run for hours: only a guard against a hang
    guard.start()
    try:
        assert p.stdout.readline().strip() == "inside", p.stderr.read() if p.poll() is not None else ""
        p.send_signal(signal.SIGINT)
        out, err = p.communicate(timeout=300)
    finally:
        guard.cancel()
        if p.poll() is None:
            p.kill()
            p.wait()
    assert out.splitlines() == ["raised inside the call", "interrupted"], (out, err)


# The command-line jobs below stop on SIGINT (measured well under 1 s): the in-flight runs
# stop at their next control step, the finished ones are written, nothing waits for a run to
# end on its own; the tests check that some work was left unrun.


class Watched:
    """A `mako` subprocess whose stderr is read as it comes (tqdm writes '\\r', not lines),
    so a test can wait for a marker instead of sleeping a fixed time."""

    def __init__(self, args: list[str]) -> None:
        self.p = subprocess.Popen([sys.executable, "-m", "mako_rs", *args], stdout=subprocess.PIPE,
                                  stderr=subprocess.PIPE, text=True)
        self.err = ""
        self._lock = threading.Lock()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        while chunk := self.p.stderr.read(1):
            with self._lock:
                self.err += chunk

    def wait_for(self, ready, timeout: float = 300.0) -> None:
        """Until ``ready()``; the timeout only guards against a hang."""
        deadline = time.monotonic() + timeout
        while not ready():
            assert self.p.poll() is None, f"exited before the marker: {self.err}"
            assert time.monotonic() < deadline, f"no marker in {timeout} s: {self.err}"
            time.sleep(0.02)

    def interrupt(self) -> None:
        """SIGINT, then wait for the exit (the timeout only guards against a hang)."""
        t0 = time.monotonic()
        self.p.send_signal(signal.SIGINT)
        self.p.wait(timeout=120)
        print(f"SIGINT to exit: {time.monotonic() - t0:.3f} s")  # shown with pytest -s, not asserted
        self._reader.join(timeout=10)
        self.out = self.p.stdout.read()


def _runs_done(text: str) -> int:
    """Runs finished according to the last progress-bar update in ``text``."""
    found = re.findall(r"(\d+)/(\d+) \[", text)
    return int(found[-1][0]) if found else 0


def test_mako_eval_all_ctrl_c_exits_130_at_once_and_keeps_finished_runs(tmp_path):
    out = tmp_path / "r"
    job = Watched(["eval", "all", "--episodes", "4", "--threads", "2", "--no-plots", "--out", str(out)])
    job.wait_for(lambda: _runs_done(job.err) >= 1)
    job.interrupt()
    assert job.p.returncode == 130, job.err
    assert "Traceback" not in job.err and "interrupted" in job.err and str(out) in job.err
    episodes = 0
    for system in mk.SYSTEMS:
        assert (out / system / "config.json").exists() and (out / system / "report.md").exists()
        episodes += len(json.loads((out / system / "episodes.json").read_text()))
    done = _runs_done(job.err)
    assert episodes >= 4 * done >= 4  # every finished run's episodes are in the report
    total = int(re.findall(r"\d+/(\d+) \[", job.err)[-1])
    assert done < total, job.err  # it stopped: the runs left were not waited for


SWEEP = textwrap.dedent("""
    # smoke.toml, longer: 8 cells of a few seconds each on one core
    name = "interrupt"
    [eval]
    methods = ["mako_robust"]
    episodes = 2
    steps = 300
    [grid]
    system = ["grn", "reactor_separator"]
    alpha = [1.1, 1.5, 1.7, 1.9]
""")


def test_mako_sweep_ctrl_c_exits_130_at_once_keeps_finished_cells_and_a_rerun_finishes(tmp_path):
    from mako_rs.sweep import load_cell

    spec = tmp_path / "spec.toml"
    spec.write_text(SWEEP)
    out = tmp_path / "s"
    args = ["sweep", str(spec), "--out", str(out), "--workers", "2", "--no-progress", "--no-plots"]

    def finished() -> list:
        return [c for c in (out / "cells").glob("*") if not c.name.startswith(".")]

    job = Watched(args)
    job.wait_for(lambda: len(finished()) >= 1)
    job.interrupt()
    assert job.p.returncode == 130, job.err
    assert "Traceback" not in job.err and "run the same command again" in job.err
    kept = finished()
    assert 1 <= len(kept) < 8
    for c in kept:
        load_cell(c)  # every kept cell is whole
    assert not list((out / "cells").glob(".tmp-*"))  # nothing partial
    assert "not run (interrupted)" in (out / "failed.json").read_text()
    assert (out / "report.md").exists()
    p = subprocess.run([sys.executable, "-m", "mako_rs", *args], check=False, capture_output=True, text=True,
                       timeout=600)
    assert p.returncode == 0, p.stderr
    assert f"({8 - len(kept)} run now, {len(kept)} already finished)" in p.stdout
    assert not (out / "failed.json").exists()


def test_dataset_too_large_for_memory_is_refused_up_front():
    # 10 tasks × 1e9 windows would need ~2 TB: refused before anything is allocated.
    with pytest.raises(ex.ConfigError, match="GiB"):
        mk.generate_dataset("grn", None, train_windows=10**9, progress=False)
