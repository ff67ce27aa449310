"""Worker processes for the evaluation runs of built-in Python baselines.

The worker knows nothing of the evaluation (docs/architecture.md: it sits with the generic
helpers): a request names the function to run, a module-level function that pickles by
reference (``module.name``), so unpickling it in the worker imports its module there.

A Python policy holds the GIL for its whole step (an NMPC step is milliseconds of IPOPT, and
IPOPT with MUMPS is not thread-safe anyway), so threads cannot run two such runs at once. The
evaluation harness (:func:`mako_rs.evaluation.evaluate_many`) therefore sends every run of a
built-in baseline (``evaluation.BASELINES``) on a shipped system to a worker process, one per
pool thread, when it has more than one worker. A run is seeded by its own job, so the
episodes are the same wherever it runs (tests/test_eval_processes.py checks it).

Why not ``multiprocessing``: its ``spawn`` start method re-runs the user's ``__main__``
module in every child (a script without an ``if __name__ == "__main__"`` guard would start
its evaluation again), and ``fork`` after the engine's threads have started can deadlock.
Here a worker is ``python -c`` on the parent's interpreter and import path; it imports
nothing of the user's.

Protocol (stdin → stdout of the worker, length-prefixed pickles): a request
``(function, args)`` → ``("ok", function(cache, *args))`` or ``("error", exception)``, where
``cache`` is a dict the worker keeps per function between requests (the evaluation's: its
prepared plans, :func:`mako_rs.evaluation.harness._run_in_worker`);
end of input stops the worker. The worker's file descriptor 1 goes to stderr, so that
nothing a C library prints can break the protocol. It ignores SIGINT: the parent stops it.
"""

from __future__ import annotations

import os
import pickle
import select
import signal
import struct
import subprocess
import sys
import threading
import warnings
from collections.abc import Callable
from typing import IO, Any

_HEADER = struct.Struct("<Q")


def _read(f: IO[bytes]) -> Any:
    head = f.read(_HEADER.size)
    if len(head) < _HEADER.size:
        return None
    (size,) = _HEADER.unpack(head)
    return pickle.loads(f.read(size))


def _write(f: IO[bytes], obj: Any) -> None:
    data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    f.write(_HEADER.pack(len(data)))
    f.write(data)
    f.flush()


def main() -> None:
    """The worker's loop (``python -c "from mako_rs._worker import main; main()"``)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    warnings.simplefilter("ignore")  # the parent has warned once already
    out = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)
    sys.stdout = sys.stderr
    inp = sys.stdin.buffer
    caches: dict[Any, dict[Any, Any]] = {}
    while (req := _read(inp)) is not None:  # unpickling the function imports its module
        fn, args = req
        try:
            res: tuple[str, Any] = ("ok", fn(caches.setdefault(fn, {}), *args))
        except BaseException as e:  # noqa: BLE001 - every failure goes back to the parent
            try:
                pickle.dumps(e)
                res = ("error", e)
            except (pickle.PicklingError, TypeError, AttributeError):
                res = ("error", RuntimeError(f"{type(e).__name__}: {e}"))
        _write(out, res)


class WorkerProcess:
    """One worker process, started on first use; ``run(fn, args, cancel)`` runs
    ``fn(cache, *args)`` there (``fn`` a module-level function) and waits for the
    answer, polling ``cancel`` (a ``_core.CancelToken``): a cancel kills the worker and
    raises KeyboardInterrupt, as a cancelled in-thread run does."""

    POLL_S = 0.2

    def __init__(self) -> None:
        self.proc: subprocess.Popen[bytes] | None = None

    def _start(self) -> subprocess.Popen[bytes]:
        env = dict(os.environ)
        path = [p for p in sys.path if isinstance(p, str) and p]
        env["PYTHONPATH"] = os.pathsep.join([*path, *filter(None, [env.get("PYTHONPATH")])])
        return subprocess.Popen([sys.executable, "-c", "from mako_rs._worker import main; main()"],
                                stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env)

    def run(self, fn: Callable[..., Any], args: tuple[Any, ...], cancel: Any = None) -> Any:
        if self.proc is None or self.proc.poll() is not None:
            self.proc = self._start()
        proc = self.proc
        assert proc.stdin is not None and proc.stdout is not None
        try:
            _write(proc.stdin, (fn, args))
        except BrokenPipeError:
            raise RuntimeError(f"evaluation worker process exited (status {proc.wait()})") from None
        while not select.select([proc.stdout], [], [], self.POLL_S)[0]:
            if cancel is not None and cancel.cancelled:
                self.close(kill=True)
                raise KeyboardInterrupt
        res = _read(proc.stdout)
        if res is None:
            status = proc.wait()
            self.proc = None
            raise RuntimeError(f"evaluation worker process exited (status {status}) during a run; see its stderr above")
        kind, value = res
        if kind == "error":
            raise value
        return value

    def close(self, kill: bool = False) -> None:
        proc, self.proc = self.proc, None
        if proc is None:
            return
        if kill:
            proc.kill()
        else:
            try:
                assert proc.stdin is not None
                proc.stdin.close()
                proc.wait(timeout=10)
            except (OSError, subprocess.TimeoutExpired):
                proc.kill()
        proc.wait()


class WorkerPool:
    """One :class:`WorkerProcess` per calling thread (a pool thread owns its worker)."""

    def __init__(self) -> None:
        self._local = threading.local()
        self._all: list[WorkerProcess] = []
        self._lock = threading.Lock()

    def run(self, fn: Callable[..., Any], args: tuple[Any, ...], cancel: Any = None) -> Any:
        w = getattr(self._local, "worker", None)
        if w is None:
            w = self._local.worker = WorkerProcess()
            with self._lock:
                self._all.append(w)
        return w.run(fn, args, cancel)

    def close(self, kill: bool = False) -> None:
        with self._lock:
            workers, self._all = self._all, []
        for w in workers:
            w.close(kill=kill)
