"""Runs of the built-in Python baselines in worker processes (mako_rs._worker): the same
episodes as in this process, errors raised as they are, a cancel kills the workers."""

from __future__ import annotations

import threading

import numpy as np
import pytest

pytest.importorskip("casadi", reason="casadi is not installed (pip install 'mako-rs[baselines]')")

from mako_rs import _core, _worker
from mako_rs.evaluation import EvalConfig, EvaluationInterrupted, evaluate, evaluate_many

pytestmark = pytest.mark.slow  # worker processes (make test-fast leaves them out)

SETTINGS = ((0.05, 0.3), (0.15, 0.7))


@pytest.fixture
def started(monkeypatch: pytest.MonkeyPatch) -> list:
    """The worker processes started during a test."""
    procs: list = []
    start = _worker.WorkerProcess._start

    def record(self: _worker.WorkerProcess):  # type: ignore[no-untyped-def]
        p = start(self)
        procs.append(p)
        return p

    monkeypatch.setattr(_worker.WorkerProcess, "_start", record)
    return procs


def _episodes(ev: dict, method: str) -> list[dict]:
    return [e for es in ev["results"][method] for e in es]


def test_worker_processes_give_the_same_episodes(started: list) -> None:
    base = {"methods": ("mako_robust", "nmpc_nominal"), "settings": SETTINGS, "episodes": 2, "steps": 15}
    here = evaluate(EvalConfig("cartpole", threads=1, **base), progress=False)  # type: ignore[arg-type]
    assert started == []  # one worker: everything in this process
    there = evaluate(EvalConfig("cartpole", threads=2, **base), progress=False)  # type: ignore[arg-type]
    assert started, "threads=2 should have sent the NMPC runs to worker processes"
    assert all(p.poll() is not None for p in started)  # closed at the end
    for m in base["methods"]:
        a, b = _episodes(here, m), _episodes(there, m)
        assert len(a) == len(b) == 4
        for x, y in zip(a, b):
            for key in ("states", "inputs", "costs"):
                np.testing.assert_array_equal(np.asarray(x[key]), np.asarray(y[key]), err_msg=f"{m} {key}")
            assert x["total_cost"] == y["total_cost"]


def test_an_error_in_a_worker_is_raised_as_it_is(started: list) -> None:
    # a bad option of a baseline: its factory is built in the worker, which fails there
    from mako_rs.exceptions import ConfigError

    cfg = EvalConfig("cartpole", methods=("nmpc_oracle",), settings=SETTINGS, episodes=1, steps=5, threads=2,
                     method_options={"nmpc_oracle": {"horizon": 0}})
    with pytest.raises(ConfigError, match="horizon"):
        evaluate(cfg, progress=False)
    assert started and all(p.poll() is not None for p in started)


def test_a_cancel_stops_the_worker_processes(started: list) -> None:
    token = _core.CancelToken()
    cfg = EvalConfig("grn", methods=("nmpc_oracle",), episodes=1, steps=400, threads=2)
    timer = threading.Timer(3.0, token.cancel)
    timer.start()
    try:
        with pytest.raises(EvaluationInterrupted) as err:
            evaluate_many([cfg], progress=False, cancel=token)
    finally:
        timer.cancel()
    assert err.value.done < err.value.total
    assert started and all(p.poll() is not None for p in started)
