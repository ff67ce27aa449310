"""Ctrl-C stops long Rust calls promptly (KeyboardInterrupt), and a dataset that cannot fit
in memory is refused before anything is allocated."""

import signal
import subprocess
import sys
import textwrap
import time

import mako_rs as mk
import pytest
from mako_rs import exceptions as ex

LONG_LOOP = textwrap.dedent("""
    import numpy as np, mako_rs as mk
    from mako_rs import _core
    m = mk.pretrained("reactor_separator"); cfg = mk.controller_config("reactor_separator")
    x0 = np.stack([_core.sample_initial_state("reactor_separator", i) for i in range(50)])
    print("start", flush=True)
    try:
        _core.run_batch("reactor_separator", (m._inner, cfg), [(np.array([300., 300.]), x0, len(x0), 100000, 0)],
                        threads=1)
    except KeyboardInterrupt:
        print("interrupted", flush=True)
""")
LONG_DATASET = textwrap.dedent("""
    import mako_rs as mk
    print("start", flush=True)
    try:
        mk.generate_dataset("reactor_separator", None, train_windows=2_000_000, progress=False)
    except KeyboardInterrupt:
        print("interrupted", flush=True)
""")


@pytest.mark.parametrize("script", [LONG_LOOP, LONG_DATASET], ids=["closed_loop", "dataset"])
def test_ctrl_c_interrupts_long_calls(script):
    p = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    assert p.stdout.readline().strip() == "start"
    time.sleep(1.0)
    p.send_signal(signal.SIGINT)
    # The work would run for hours; ending (with KeyboardInterrupt caught) within the
    # timeout is the proof that Ctrl-C reached it.
    out, _ = p.communicate(timeout=60)
    assert "interrupted" in out


def test_mako_eval_ctrl_c_keeps_finished_runs(tmp_path):
    p = subprocess.Popen([sys.executable, "-m", "mako_rs", "eval", "reactor_separator", "--episodes", "10",
                          "--threads", "1", "--no-plots", "--no-progress", "--out", str(tmp_path / "r")],
                         stderr=subprocess.PIPE, text=True)
    time.sleep(6.0)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130, err
    assert "Traceback" not in err and str(tmp_path / "r") in err
    assert (tmp_path / "r" / "config.json").exists()


def test_dataset_too_large_for_memory_is_refused_up_front():
    # 10 tasks × 1e9 windows would need ~2 TB: refused before anything is allocated.
    with pytest.raises(ex.ConfigError, match="GiB"):
        mk.generate_dataset("grn", None, train_windows=10**9, progress=False)
