"""Worker threads that Ctrl-C does not wait on (issue 28, item 5).

The closed loops run in Rust with the GIL released, so several threads run them at once;
but a run with a user's Python callback (a plant's ``step``, a policy) that blocks
(``time.sleep``, I/O) cannot be stopped from outside: the cancel token is only polled
between control steps, and only the main thread sees SIGINT. ``concurrent.futures``'
threads are joined when the interpreter exits, so after Ctrl-C such a run would hold the
process until its callback returns. :class:`DaemonPool`'s threads are daemons:
:func:`settle` gives the in-flight runs a grace period to stop at their next control step
and then leaves the ones still blocked behind (they stop at their next step, their
results unread), so the first Ctrl-C ends the call within about a second.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable, Iterable
from concurrent.futures import Future, wait
from typing import Any

# how long Ctrl-C waits for the in-flight runs to stop at their next control step
GRACE_SECONDS = 0.3


class DaemonPool:
    """A fixed pool of daemon threads with ``concurrent.futures``' submit/Future API."""

    def __init__(self, workers: int) -> None:
        self._queue: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self._workers = max(1, int(workers))
        for _ in range(self._workers):
            threading.Thread(target=self._work, daemon=True, name="mako-run").start()

    def submit(self, fn: Callable[..., Any], *args: Any) -> Future:
        fut: Future = Future()
        self._queue.put((fut, fn, args))
        return fut

    def _work(self) -> None:
        while True:
            item = self._queue.get()
            if item is None:
                return
            fut, fn, args = item
            if not fut.set_running_or_notify_cancel():
                continue
            try:
                fut.set_result(fn(*args))
            except BaseException as e:  # noqa: BLE001 - handed to the caller through the future
                fut.set_exception(e)

    def shutdown(self, cancel_futures: bool = False) -> None:
        """No new work; the threads end once the queue is empty (``cancel_futures``: the
        queued work is dropped). Does not wait."""
        if cancel_futures:
            while True:
                try:
                    item = self._queue.get_nowait()
                except queue.Empty:
                    break
                if item is not None:
                    item[0].cancel()
        for _ in range(self._workers):
            self._queue.put(None)


def settle(futures: Iterable[Future], grace: float = GRACE_SECONDS) -> None:
    """Wait at most ``grace`` seconds for ``futures`` (after their runs were cancelled);
    those still running are left behind."""
    running = [f for f in futures if not f.done()]
    if running:
        wait(running, timeout=grace)
