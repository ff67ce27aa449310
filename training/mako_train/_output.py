"""Training outputs whole or absent, one writer at a time (issue 28): mako_rs's advisory
lock and atomic file (``mako_rs._atomic``) where mako_rs is installed (``mako train`` runs
through it); without it, a temporary file unique to the process renamed into place, no
lock."""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

try:
    from mako_rs._atomic import atomic_file, output_lock
except ImportError:  # mako-train alone

    @contextlib.contextmanager
    def output_lock(target: str | os.PathLike[str], what: str = "output") -> Iterator[None]:  # type: ignore[misc]
        yield

    @contextlib.contextmanager
    def atomic_file(target: str | os.PathLike[str], suffix: str = "") -> Iterator[Path]:  # type: ignore[misc]
        target = Path(target).absolute()
        fd, name = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.tmp-", suffix=suffix)
        os.close(fd)
        tmp = Path(name)
        try:
            yield tmp
            umask = os.umask(0)
            os.umask(umask)
            os.chmod(tmp, 0o666 & ~umask)  # a new file's mode, not mkstemp's 0600
            os.replace(tmp, target)
        finally:
            tmp.unlink(missing_ok=True)


__all__ = ["atomic_file", "output_lock"]
