"""Output that is whole or absent, and one writer at a time (issue 28, items 1 and 2).

- :func:`output_lock`: an advisory lock (``fcntl.flock``) on the file ``.NAME.lock`` beside
  the target ``NAME`` (a folder or a file), taken before any work and holding the writer's
  PID. A second writer fails at once with :class:`OutputBusyError` (an ``OSError``: one line,
  exit 1 on the command line) naming the holder's PID. Reentrant within one process. The
  lock file stays beside a target that exists; where none was written (a refused or failed
  first write) it is removed too.
- :func:`staged_folder`: everything is written into a hidden staging folder beside the
  target (``.NAME.staging-XXXX``) and swapped into place at the end, so that after SIGKILL,
  SIGINT or an exception a reader finds the complete old folder or the complete new one
  (or none on a first run), never a mix. The swap is one ``renameat2(RENAME_EXCHANGE)``
  where the file system has it (Linux), else two renames (the target is briefly absent,
  never mixed). Entries of the old folder that the writer does not own (another command's
  subfolder in the same ``--out``) are carried over into the new folder.
- :func:`atomic_file`: a file written under a temporary name unique to the process
  (``tempfile.mkstemp`` in the target's folder) and ``os.replace``-d into place.

Leftovers of a killed writer (staging folders, old folders, temporary files) have hidden
names, and are removed by the next writer of the same target once it holds the lock.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import fcntl
import glob
import os
import shutil
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path

from mako_rs.exceptions import MakoIOError

_held: dict[str, list] = {}  # lock path -> [fd, depth] (reentrant within the process)


class OutputBusyError(MakoIOError):
    """Another process is writing the same output (it holds the lock)."""


def lock_path(target: str | os.PathLike[str]) -> Path:
    t = Path(target).absolute()
    return t.with_name(f".{t.name}.lock")


@contextlib.contextmanager
def output_lock(target: str | os.PathLike[str], what: str = "output", wait: bool = False) -> Iterator[Path]:
    """Hold the advisory lock of ``target`` (creating its parent folder); a second holder
    in another process gets :class:`OutputBusyError` naming this process's PID, or with
    ``wait`` waits for it (for a short write that several processes share, such as a
    sweep's report)."""
    lp = lock_path(target)
    key = str(lp)
    if key in _held:
        _held[key][1] += 1
        try:
            yield lp
        finally:
            _held[key][1] -= 1
        return
    fd = _acquire(lp, target, what, wait)
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        _held[key] = [fd, 1]
        yield lp
    finally:
        _held.pop(key, None)
        with contextlib.suppress(OSError):
            os.ftruncate(fd, 0)
            if not os.path.lexists(target):
                # nothing was written (a first write that failed or was refused): no lock
                # file left behind either; removed while held, so a process that opened it
                # meanwhile finds it gone once it gets the lock and takes a new one (_acquire)
                os.unlink(lp)
        os.close(fd)  # releases the lock


def _acquire(lp: Path, target: str | os.PathLike[str], what: str, wait: bool) -> int:
    """The locked file descriptor of the lock file ``lp`` (the file at ``lp`` now, not one
    its last holder removed)."""
    while True:
        try:
            lp.parent.mkdir(parents=True, exist_ok=True)
            fd = os.open(lp, os.O_RDWR | os.O_CREAT, 0o666)
        except OSError as e:
            raise MakoIOError(e.errno, f"cannot write here: {e.strerror}", str(e.filename or lp.parent)) from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | (0 if wait else fcntl.LOCK_NB))
        except BaseException as e:
            if not isinstance(e, OSError):  # Ctrl-C while waiting
                os.close(fd)
                raise
            holder = _read_pid(fd)
            os.close(fd)
            if e.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise MakoIOError(e.errno, f"cannot lock {lp.name}: {e.strerror}", str(target)) from None
            raise OutputBusyError(errno.EBUSY, f"another mako process (PID {holder}) is writing this {what} now "
                                  f"(lock {lp}); wait for it or choose another output", str(target)) from None
        held, now = os.fstat(fd), _stat(lp)
        if now is not None and (now.st_dev, now.st_ino) == (held.st_dev, held.st_ino):
            return fd
        os.close(fd)  # its holder removed it before we got it: lock the one there now


def _stat(path: Path) -> os.stat_result | None:
    try:
        return os.stat(path)
    except FileNotFoundError:
        return None


def _read_pid(fd: int) -> str:
    for _ in range(20):  # the holder writes its PID right after taking the lock
        text = os.pread(fd, 32, 0).decode(errors="replace").strip()
        if text:
            return text
        time.sleep(0.005)
    return "unknown"


def _leftovers(target: Path, kinds: tuple[str, ...]) -> list[Path]:
    return sorted(p for kind in kinds for p in target.parent.glob(f".{glob.escape(target.name)}.{kind}-*"))


def clean_leftovers(target: str | os.PathLike[str], own: Callable[[str], bool] = lambda name: True) -> None:
    """Remove the staging and old folders a killed writer of ``target`` left (call with the
    lock held). Entries in them that the writer does not own (``own(name)`` false) are moved
    back into the target where it has no entry of that name, so nothing of the user's is
    lost; an old folder found where the target is missing (a kill between the two renames
    of the fallback swap) is put back in place."""
    target = Path(target).absolute()
    for left in _leftovers(target, ("old",)):
        if not target.exists() and left.is_dir() and any(left.iterdir()):
            os.rename(left, target)
    for left in _leftovers(target, ("staging", "old")):
        if not left.is_dir():
            left.unlink(missing_ok=True)
            continue
        _carry_foreign(left, target, own)
        shutil.rmtree(left, ignore_errors=True)


def _carry_foreign(src: Path, dst: Path, own: Callable[[str], bool]) -> None:
    """Move the entries of ``src`` that the writer does not own into ``dst`` (each one
    rename); an entry ``dst`` already has stays where it is."""
    if not dst.is_dir():
        return
    for entry in list(src.iterdir()):
        if own(entry.name) or (dst / entry.name).exists():
            continue
        os.rename(entry, dst / entry.name)


_RENAME_EXCHANGE = 2
_AT_FDCWD = -100


def _exchange(a: Path, b: Path) -> bool:
    """Swap two paths atomically (Linux renameat2); False where not available."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        fn = libc.renameat2
    except (OSError, AttributeError):
        return False
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    if fn(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.ENOSYS, errno.EINVAL, errno.ENOTSUP, errno.EOPNOTSUPP, errno.EPERM):
        return False
    raise OSError(err, os.strerror(err), str(b))


def _umask_mode() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return 0o777 & ~mask


@contextlib.contextmanager
def staged_folder(target: str | os.PathLike[str], own: Callable[[str], bool] = lambda name: True) -> Iterator[Path]:
    """Yield a fresh staging folder beside ``target``; on a normal exit it replaces
    ``target`` as a whole (entries of the old target that ``own`` does not claim are kept
    in the new one); on an exception it is removed and ``target`` is left as it was. Call
    with :func:`output_lock` held."""
    target = Path(target).absolute()
    if target.is_symlink():  # a link to the results folder: the folder is replaced, the link stays
        target = target.resolve()
    if target.exists() and not target.is_dir():
        raise MakoIOError(errno.ENOTDIR, "exists and is not a directory", str(target))
    target.parent.mkdir(parents=True, exist_ok=True)
    clean_leftovers(target, own)
    try:
        stage = Path(tempfile.mkdtemp(dir=target.parent, prefix=f".{target.name}.staging-"))
    except OSError as e:
        raise MakoIOError(e.errno, f"cannot write results: {e.strerror}", str(target.parent)) from None
    carrying = False  # from here the staging folder may hold the old target's foreign entries
    old: Path | None = None
    try:
        os.chmod(stage, _umask_mode())
        yield stage
        if not target.exists():
            os.rename(stage, target)
            return
        carrying = True
        _carry_foreign(target, stage, own)
        if not _exchange(stage, target):
            old = Path(tempfile.mkdtemp(dir=target.parent, prefix=f".{target.name}.old-"))
            os.rename(target, old)  # a kill here: the next writer puts `old` back in place
            os.rename(stage, target)
            stage = old
        # `stage` is now the old folder
        shutil.rmtree(stage, ignore_errors=True)
    except BaseException:
        if old is not None and not target.exists():
            os.rename(old, target)  # interrupted between the fallback's two renames
        if stage.exists():
            if carrying and target.is_dir():
                _carry_foreign(stage, target, own)
            shutil.rmtree(stage, ignore_errors=True)
        raise


_TMP_MARK = ".tmp-"  # atomic_file's temporary of TARGET is .TARGET.tmp-XXXX[suffix]


def atomic_target_of(name: str) -> str | None:
    """The target's name when ``name`` is a temporary file of :func:`atomic_file`, else None."""
    if name.startswith(".") and _TMP_MARK in name:
        return name[1:name.rindex(_TMP_MARK)]
    return None


def discard_leftovers(target: str | os.PathLike[str]) -> None:
    """Remove the temporary files of :func:`atomic_file` that a killed writer of ``target``
    left beside it (call with :func:`output_lock` held: a live writer's file goes too)."""
    target = Path(target).absolute()
    for left in target.parent.glob(f".{glob.escape(target.name)}{_TMP_MARK}*"):
        left.unlink(missing_ok=True)


@contextlib.contextmanager
def atomic_file(target: str | os.PathLike[str], suffix: str = "") -> Iterator[Path]:
    """Yield a temporary path unique to this process in ``target``'s folder (hidden, ending
    in ``suffix``); on a normal exit it replaces ``target`` (``os.replace``), on an
    exception it is removed. Temporary files a killed writer left are removed first (call
    with :func:`output_lock` held)."""
    target = Path(target).absolute()
    discard_leftovers(target)
    fd, name = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}{_TMP_MARK}", suffix=suffix)
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        # the mode a new file gets (mkstemp's is 0600, and a writer may make its own file,
        # as safetensors' save_file does): set after writing
        os.chmod(tmp, 0o666 & _umask_mode())
        os.replace(tmp, target)
    finally:
        tmp.unlink(missing_ok=True)
