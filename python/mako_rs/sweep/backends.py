"""Where cells run. `local`: a pool of threads on this machine, one cell per thread, each
cell's closed loop in Rust with the GIL released. `ray`: one Ray task per cell (1 CPU), the
model files sent once through the object store as bytes, so a worker needs no path of this
machine. The driver (this process) writes every finished cell as it arrives; a lost worker's
cell is submitted again, at most `retries` times, and a cell that still fails is listed.

Ctrl-C (KeyboardInterrupt on the main thread): no new cell starts; the in-flight cells stop
within one control step (local: a CancelToken shared by them; Ray: ray.cancel); a cell that
had finished is still written, a stopped one is not (nothing partial is kept).

Ray is imported only when chosen (the `ray` extra: pip install 'mako-rs[ray]')."""

from __future__ import annotations

import os
import socket
import time
import traceback
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, wait
from dataclasses import dataclass, field
from typing import Any

from mako_rs import _core
from mako_rs._model import KoopmanModel
from mako_rs._threads import DaemonPool, settle
from mako_rs.exceptions import MakoError
from mako_rs.sweep.identity import Cell, engine_fingerprint
from mako_rs.sweep.run import loaded_models, run_cell
from mako_rs.sweep.store import CellStore

BACKENDS = ("local", "ray")


class SweepInterrupted(KeyboardInterrupt):
    """Ctrl-C during a sweep: the finished cells are on disk; `outcome` says how far it got."""

    def __init__(self, outcome: Outcome) -> None:
        super().__init__(f"interrupted after {len(outcome.finished)} cells of this run")
        self.outcome = outcome


@dataclass
class Outcome:
    finished: list[str] = field(default_factory=list)  # cell ids written by this run
    failed: dict[str, str] = field(default_factory=dict)  # cell id -> last error
    attempts: dict[str, int] = field(default_factory=dict)  # cell id -> tries (finished or not)
    lost: int = 0  # attempts lost to a dead worker or node (retried)


class _Driver:
    """What every backend does with a finished or failed attempt."""

    def __init__(self, store: CellStore, bar: Any, backend: str) -> None:
        self.store, self.bar, self.backend = store, bar, backend
        self.outcome = Outcome()

    def start(self, cell: Cell) -> None:
        self.outcome.attempts[cell.id] = self.outcome.attempts.get(cell.id, 0) + 1

    def finish(self, cell: Cell, ev: dict[str, Any], where: str) -> None:
        info = {"backend": self.backend, "ran_on": where, "attempts": self.outcome.attempts.get(cell.id, 1)}
        if self.store.write(cell, ev, info):
            self.outcome.finished.append(cell.id)
            self.outcome.failed.pop(cell.id, None)
            self.bar.update(1, sum(len(e) for per in ev["results"].values() for e in per))

    def fail(self, cell: Cell, err: str) -> None:
        self.outcome.failed[cell.id] = err


def run_local(cells: list[Cell], store: CellStore, model: Callable[[str], Any], bar: Any,
              workers: int | None = None) -> Outcome:
    """Cells on this machine: `workers` at a time (default: all cores), one thread each."""
    drv = _Driver(store, bar, "local")
    workers = max(1, min(workers or os.cpu_count() or 1, len(cells) or 1))
    pool = DaemonPool(workers)  # a cell blocked in a user's callback does not hold Ctrl-C
    token = _core.CancelToken()  # shared by every in-flight cell: Ctrl-C stops them all
    todo = list(cells)
    running: dict[Any, Cell] = {}

    def collect(fut: Any, cell: Cell) -> None:
        try:
            ev = fut.result()
        except KeyboardInterrupt:  # stopped by the token (EvaluationInterrupted): not finished
            return
        except MakoError as e:
            drv.fail(cell, f"{type(e).__name__}: {e}")
            return
        except Exception:  # noqa: BLE001 - a cell's own bug is listed, the sweep goes on
            drv.fail(cell, traceback.format_exc(limit=3))
            return
        drv.finish(cell, ev, "local")

    try:
        while todo or running:
            while todo and len(running) < workers:
                cell = todo.pop(0)
                drv.start(cell)
                running[pool.submit(run_cell, cell.config, loaded_models(cell.config, model), 1, token)] = cell
            done, _ = wait(list(running), return_when=FIRST_COMPLETED)
            for fut in done:
                collect(fut, running[fut])
                del running[fut]  # only once written: a Ctrl-C meanwhile still keeps the cell
    except KeyboardInterrupt:
        # Submit nothing more, stop the in-flight cells at their next control step, wait for
        # them a moment (mako_rs._threads), then keep those that had finished.
        token.cancel()
        pool.shutdown(cancel_futures=True)
        settle(running)
        for fut, cell in running.items():
            if fut.done() and not fut.cancelled():
                collect(fut, cell)
        raise SweepInterrupted(drv.outcome) from None
    pool.shutdown()
    return drv.outcome


# --- Ray ------------------------------------------------------------------------------

_WORKER_MODELS: dict[str, Any] = {}  # per worker process: SHA-256 -> KoopmanModel


def _ray_cell(config: dict[str, Any], paths: list[str], shas: list[str],
              *blobs: bytes) -> tuple[dict[str, Any], str, dict[str, str]]:
    """The Ray task: models from the bytes Ray hands over (one object per file, fetched to
    this node once), cached per worker by content. Returns the evaluation, where it ran and
    the worker's engine fingerprint (a worker with another build must not fill the cell)."""
    by_path = {}
    for path, sha, blob in zip(paths, shas, blobs):
        if sha not in _WORKER_MODELS:
            _WORKER_MODELS[sha] = KoopmanModel.from_bytes(bytes(blob), path)
        by_path[path] = _WORKER_MODELS[sha]
    ev = run_cell(config, loaded_models(config, by_path.__getitem__))
    return ev, f"{socket.gethostname()}:{os.getpid()}", engine_fingerprint()


def import_ray() -> Any:
    try:
        import ray  # lazy: ray is optional (the ray backend)
    except ImportError:
        raise MakoError("the ray backend needs Ray: pip install 'mako-rs[ray]' (or pip install ray)") from None
    return ray


def init_ray(address: str | None, num_cpus: int | None, object_store_mb: int = 512) -> bool:
    """Join the cluster at ``address`` or start a local Ray on the spot (``num_cpus``, no
    dashboard, a small object store); True when this call started it."""
    ray = import_ray()
    if ray.is_initialized():
        return False
    kw: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False,
                          "configure_logging": True, "logging_level": "warning"}
    if address:
        ray.init(address=address, **kw)
    else:
        ray.init(num_cpus=num_cpus or os.cpu_count(), object_store_memory=object_store_mb << 20, **kw)
    return True


def run_ray(cells: list[Cell], store: CellStore, bar: Any, address: str | None = None,
            num_cpus: int | None = None, retries: int = 2, max_in_flight: int | None = None) -> Outcome:
    """Cells as Ray tasks. A task lost with its worker or node is submitted again (at most
    ``retries`` more times); an error raised by the cell itself is not retried (it would
    fail the same way) and the cell is listed as failed."""
    ray = import_ray()
    from ray.exceptions import RayTaskError, TaskCancelledError  # lazy: ray is optional

    started = init_ray(address, num_cpus)
    drv = _Driver(store, bar, "ray")
    try:
        refs: dict[str, Any] = {}
        for cell in cells:
            for p in cell.model_paths():
                if p not in refs:
                    with open(p, "rb") as f:
                        refs[p] = ray.put(f.read())
        task = ray.remote(num_cpus=1, max_retries=0)(_ray_cell)
        cpus = int(ray.cluster_resources().get("CPU", 1))
        limit = max_in_flight or max(4, 2 * cpus)
        todo = list(cells)
        running: dict[Any, Cell] = {}

        def submit(cell: Cell) -> None:
            drv.start(cell)
            paths = cell.model_paths()
            ref = task.remote(cell.config, paths, [cell.model_sha[p] for p in paths], *[refs[p] for p in paths])
            running[ref] = cell

        def collect(ref: Any, retry: bool = True) -> None:
            cell = running.pop(ref)
            try:
                ev, where, engine = ray.get(ref)
            except RayTaskError as e:  # the cell's own error: deterministic, not retried
                drv.fail(cell, str(e.cause if getattr(e, "cause", None) else e).strip().splitlines()[-1])
                return
            except (ray.exceptions.RayError, TaskCancelledError) as e:  # a lost worker or node
                drv.outcome.lost += 1
                drv.fail(cell, f"{type(e).__name__}: {str(e).strip().splitlines()[0]}")
                if retry and drv.outcome.attempts[cell.id] <= retries:
                    todo.insert(0, cell)
                return
            if engine != cell.engine:
                drv.fail(cell, f"ran on {where} with engine {engine}, not this driver's {cell.engine}: "
                               "install the same mako-rs build on every node")
                return
            drv.finish(cell, ev, where)

        try:
            while todo or running:
                while todo and len(running) < limit:
                    submit(todo.pop(0))
                ready, _ = ray.wait(list(running), num_returns=1, timeout=1.0)
                for ref in ready:
                    collect(ref)
        except KeyboardInterrupt:
            # Keep what had finished, stop the rest at once (force: the worker process is
            # ended, the cell is not written).
            if running:
                ready, _ = ray.wait(list(running), num_returns=len(running), timeout=0)
                for ref in ready:
                    collect(ref, retry=False)
            for ref in running:
                ray.cancel(ref, force=True)
            raise SweepInterrupted(drv.outcome) from None
    finally:
        if started:
            ray.shutdown()
    return drv.outcome


class Progress:
    """A progress bar over cells (tqdm: rate and time left), episodes per second alongside."""

    def __init__(self, total: int, done: int, desc: str, enabled: bool) -> None:
        self.t0, self.episodes, self.bar = time.perf_counter(), 0, None
        if enabled:
            try:
                from tqdm import tqdm  # lazy: tqdm is optional

                self.bar = tqdm(total=total, initial=done, desc=desc, unit="cell", smoothing=0.1)
            except ImportError:
                pass

    def update(self, cells: int, episodes: int = 0) -> None:
        self.episodes += episodes
        if self.bar is not None:
            self.bar.set_postfix_str(f"{self.episodes / max(time.perf_counter() - self.t0, 1e-9):.3g} episodes/s",
                                     refresh=False)
            self.bar.update(cells)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
