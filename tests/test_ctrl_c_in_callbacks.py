"""The first Ctrl-C (SIGINT) while a user's Python callback blocks stops every loop at once
and keeps what had finished: run_episodes on several threads or one, `mako eval --plant` (one
thread or several), `mako tune --plant` (the candidates scored so far), collect_dataset (in a
blocking step and between fast ones; nothing written). The long Rust calls:
tests/test_interrupt.py.

Each signal goes to its own process once its plant has said that it blocks, and the plant
says so only when what must be kept has been handed back (a condition, not a pause). The
blocking step would take 60 s; the timeout of 30 s on the exit only tells a stop from a hang
(the stop itself takes well under a second, shown with pytest -s, not asserted)."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
from helpers import child_env
from test_runner import SPEC, toy_model

pytestmark = pytest.mark.slow  # SIGINT to child processes (make test-fast leaves them out)

ENV = child_env(PYTHONUNBUFFERED="1")  # the plants import tests/test_runner.py

# A plant of tests/test_runner.py: the first setting (a > 0.8) runs through; the step of every
# other setting blocks once the first setting's run has been handed back. That is known when
# the thread that ran it steps another run (on one thread: the next run; on a pool of
# threads: that thread has set the run's result and taken the next one from the queue),
# which is why there is a third setting: with two threads, one blocks in the second setting
# while the other hands the first back and takes the third.
PLANT = textwrap.dedent("""
    import threading, time
    import numpy as np
    import mako_rs as mk
    from test_runner import SPEC, reset, step

    ran_first = set()
    handed_back = threading.Event()
    said = threading.Lock()  # one "blocking" line: two threads' prints would interleave

    def blocking_step(x, u, theta, rng):
        me = threading.current_thread()
        if theta[0] > 0.8:
            ran_first.add(me)
            return step(x, u, theta, rng)
        if me in ran_first:
            handed_back.set()
        handed_back.wait(60)
        if said.acquire(blocking=False):
            print("blocking", flush=True)
        time.sleep(60)
        return step(x, u, theta, rng)

    PLANT = mk.System(SPEC, blocking_step, reset, settings=[(0.9, 0.4), (0.75, 0.8), (0.7, 0.6)],
                      cost=lambda x, u: float((x[0] - 1.0) ** 2))
    """)


def interrupt_when_blocked(cmd: list[str], cwd: Path, marker: str = "blocking") -> tuple[int, str, str]:
    """Start ``cmd``, send SIGINT once its plant prints ``marker``; (status, stdout, stderr)."""
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV, cwd=cwd)
    try:
        lines = []
        while True:
            line = p.stdout.readline()
            assert line, f"exited before blocking: {p.wait()} {p.stderr.read()}"
            lines.append(line)
            if line.strip() == marker:
                break
        t0 = time.monotonic()
        p.send_signal(signal.SIGINT)
        out, err = p.communicate(timeout=30)  # the blocked step alone would take 60 s
        print(f"{' '.join(Path(c).name for c in cmd[1:4])}: exit {p.returncode} "
              f"{time.monotonic() - t0:.2f} s after SIGINT")
        return p.returncode, "".join(lines) + out, err
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()


def test_ctrl_c_stops_run_episodes_on_several_threads_with_the_finished_runs(tmp_path):
    (tmp_path / "blocking_plant.py").write_text(PLANT)
    (tmp_path / "run.py").write_text(textwrap.dedent("""
        import sys
        import mako_rs as mk
        from mako_rs.evaluation import EvaluationInterrupted
        from blocking_plant import PLANT
        from test_runner import Proportional

        try:
            mk.run_episodes(PLANT, methods=(), policies={"p": Proportional}, episodes=2, steps=5, threads=2,
                            progress=False)
        except EvaluationInterrupted as e:
            eps = e.partial[0]["results"]["p"]
            print("interrupted", e.done, len(eps[0]), len(eps[1]), flush=True)
            sys.exit(130)
        print("not interrupted", flush=True)
        """))
    rc, out, err = interrupt_when_blocked([sys.executable, "run.py"], tmp_path)
    assert rc == 130, err
    assert out.strip().splitlines()[-1] == "interrupted 1 2 0", out  # the first setting's 2 episodes kept


@pytest.mark.parametrize("threads", ["1", "2"])
def test_ctrl_c_stops_mako_eval_with_a_python_plant(tmp_path, threads):
    (tmp_path / "blocking_plant.py").write_text(PLANT)
    model = toy_model(tmp_path)
    out = tmp_path / "R"
    cmd = [sys.executable, "-m", "mako_rs", "eval", "--plant", "blocking_plant.py:PLANT", "--mako-model", str(model),
           "--methods", "mako_frozen", "--episodes", "2", "--steps", "5", "--threads", threads, "--out", str(out),
           "--no-plots", "--no-progress"]
    rc, _out, err = interrupt_when_blocked(cmd, tmp_path)
    assert rc == 130, err
    assert "interrupted: 1 of 3 runs finished" in err and "Traceback" not in err, err
    episodes = json.loads((out / "episodes.json").read_text())  # the finished run's episodes, written
    assert [(e["setting"], e["episode"]) for e in episodes] == [(0, 0), (0, 1)]


def test_ctrl_c_stops_mako_tune_with_the_candidates_scored_so_far(tmp_path):
    # one setting, one episode of 10 steps per candidate: the step blocks in the third
    # candidate (after MAKO-frozen's and the first candidate's episodes)
    (tmp_path / "counting_plant.py").write_text(textwrap.dedent("""
        import time
        from test_runner import SPEC, reset, step as _step

        calls = [0]

        def step(x, u, theta, rng):
            calls[0] += 1
            if calls[0] == 25:
                print("blocking", flush=True)
                time.sleep(60)
            return _step(x, u, theta, rng)
        """))
    model = toy_model(tmp_path)
    before = model.read_bytes()
    table = tmp_path / "table.md"
    cmd = [sys.executable, "-m", "mako_rs", "tune", str(model), "--plant", "counting_plant.py", "--settings",
           "0.9,0.4", "--episodes", "1", "--steps", "10", "--no-progress", "--table", str(table), "--law", "robust"]
    rc, out, err = interrupt_when_blocked(cmd, tmp_path)
    assert rc == 130, err
    assert "Traceback" not in err and "interrupted: 1 of " in err and "candidates scored" in err, err
    rows = [ln for ln in out.splitlines() if ln.startswith("| ") and "alpha" not in ln]
    assert len(rows) == 1, out  # the one candidate that finished, scored against MAKO-frozen
    assert model.read_bytes() == before and not table.exists()  # nothing recorded or written
    assert SPEC.name == "scalar_toy"


BLOCKING = """
import sys, time
import numpy as np
import mako_rs as mk
from mako_rs.evaluation import EvaluationInterrupted

spec = mk.SystemSpec("tank", state_dim=1, input_dim=1, u_low=0.0, u_high=1.0, x_ref=0.5, q=1.0, r=0.01,
                     param_names=["a"])

def step(x, u, theta, rng):
    if theta[0] > 0.5:  # the second setting blocks (60 s) once the first has finished
        print("blocking", flush=True)
        time.sleep(60)
    return x + 0.1 * (u - theta[0] * np.sqrt(np.maximum(x, 0.0)))

class P:
    def step(self, x):
        return np.array([0.5])

system = mk.System(spec, step, lambda theta, rng: np.array([0.3]), settings=[[0.4], [0.6]],
                   cost=lambda x, u: float((x[0] - 0.5) ** 2))
try:
    mk.run_episodes(system, methods=(), policies={"p": lambda theta: P()}, episodes=2, steps=5, progress=False)
except EvaluationInterrupted as e:
    eps = e.partial[0]["results"]["p"]
    print("interrupted", e.done, len(eps[0]), len(eps[1]), flush=True)
    sys.exit(130)
print("not interrupted", flush=True)
"""


def test_ctrl_c_in_a_blocking_python_plant_step_stops_run_episodes_with_the_finished_runs(tmp_path):
    script = tmp_path / "blocking.py"
    script.write_text(BLOCKING)
    p = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True, env=ENV)
    try:
        assert p.stdout is not None
        assert p.stdout.readline().strip() == "blocking"
        p.send_signal(signal.SIGINT)
        out, err = p.communicate(timeout=30)  # the blocking step alone would take 60 s
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert p.returncode == 130, err
    # the first setting's run (2 episodes) is kept; the blocked one has none
    assert out.strip().splitlines()[-1] == "interrupted 1 2 0", out


COLLECT = """
import sys, time
from pathlib import Path
import numpy as np
import mako_rs as mk

spec = mk.SystemSpec("tank", state_dim=1, input_dim=1, u_low=0.0, u_high=1.0, x_ref=0.5, q=1.0, r=0.01,
                     param_names=["a"])
calls = [0]

def step(x, u, theta, rng):
    calls[0] += 1
    if calls[0] == 500:  # well inside the collection (the probe is call 1)
        print(sys.argv[1], flush=True)
        if sys.argv[1] == "blocking":
            time.sleep(60)
    return x + 0.1 * (u - theta[0] * np.sqrt(np.maximum(x, 0.0)))

out = Path("tank.npz")
try:
    mk.collect_dataset(mk.System(spec, step, lambda theta, rng: rng.uniform(0.2, 0.8, size=1)), [[0.4], [0.6]], out,
                       train_windows=10**7, val_windows=0, test_windows=0, progress=False)
except KeyboardInterrupt:
    print("interrupted", calls[0] < 10**6, out.exists(), sorted(p.name for p in Path(".").iterdir()), flush=True)
    sys.exit(130)
print("not interrupted", flush=True)
"""


@pytest.mark.parametrize("marker", ["blocking", "stepping"])
def test_ctrl_c_stops_collect_dataset_and_writes_nothing(tmp_path, marker):
    # "blocking": the signal arrives in a step that sleeps; "stepping": between fast steps,
    # while the core runs the episode
    (tmp_path / "collect.py").write_text(COLLECT)
    rc, out, err = interrupt_when_blocked([sys.executable, "collect.py", marker], tmp_path, marker)
    assert rc == 130, err
    assert out.strip().splitlines()[-1] == "interrupted True False ['collect.py']", out
