"""The store of finished sweep cells: OUT/cells/NAME/, one folder per cell, written
atomically, checked on every read.

Layout of OUT/cells/NAME/ (NAME = SYSTEM-METHODS-ID12): the evaluation's own files
(`config.json`, `episodes.csv`/`.json`, `summary.csv`, `trajectories.npz`, `report.md`) and
`cell.json` (format tag, id, swept values, engine fingerprint, SHA-256 of the episode,
trajectory and config files and of the record itself, attempts, where and how long it ran).
The folder is written as OUT/cells/.tmp-NAME.PID@HOST and renamed into place, so a cell is
either there whole or not at all; a leftover of a killed writer is removed by the next
store on that host once its PID is gone (never one of a writer still at work: several
sweeps may share one OUT). Any I/O failure is a MakoIOError naming the path.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import socket
import time
import warnings
from pathlib import Path
from typing import Any

from mako_rs.exceptions import MakoError, MakoIOError
from mako_rs.sweep.identity import Cell, sha256_file

CELL_FORMAT = "mako-sweep-cell"
CELL_VERSION = 1
CHECKED_FILES = ("episodes.json", "trajectories.npz", "config.json")


class SweepFileError(MakoError):
    """A cell folder that is not a complete, intact sweep cell."""


def io_error(path: Any, doing: str, e: OSError) -> MakoIOError:
    """The MakoIOError for an OSError met while ``doing`` something to ``path``."""
    if isinstance(e, MakoIOError):
        return e
    where = e.filename if e.filename is not None else path
    return MakoIOError(f"{where}: {doing} ({e.strerror or e})")


class CellStore:
    """OUT/cells: finished cells, one folder each, written atomically."""

    def __init__(self, out: Path) -> None:
        self.root = Path(out) / "cells"
        try:
            self.root.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise io_error(self.root, "cannot create the cell store", e) from None
        for stale in self.root.glob(".tmp-*"):  # a writer killed mid-write, not one at work
            if not _writer_alive(stale.name):
                shutil.rmtree(stale, ignore_errors=True)

    def folder(self, cell: Cell) -> Path:
        return self.root / cell.name

    def done(self, cell: Cell) -> bool:
        """Finished and intact; a damaged folder is moved aside (the cell runs again)."""
        d = self.folder(cell)
        if not d.exists():
            return False
        try:
            load_cell(d, cell.id)
            return True
        except SweepFileError as e:
            aside = self.root / f".corrupt-{cell.name}-{int(time.time())}"
            try:
                d.rename(aside)
            except OSError as err:
                raise io_error(d, "cannot move a damaged cell aside", err) from None
            warnings.warn(f"{e}; moved to {aside.name}, the cell runs again", stacklevel=2)
            return False

    def write(self, cell: Cell, ev: dict[str, Any], info: dict[str, Any]) -> bool:
        """Write a finished cell; False (and nothing written) when it is already there."""
        # lazy: `import mako_rs` leaves mako_rs.report unloaded (mk.report on first use)
        from mako_rs.report import write_results

        final = self.folder(cell)
        if final.exists():
            return False
        tmp = self.root / f".tmp-{cell.name}.{os.getpid()}@{socket.gethostname()}"
        shutil.rmtree(tmp, ignore_errors=True)
        try:
            write_results(ev, tmp, plots=False, lock=False)  # tmp is this process's own name
            record = {"format": CELL_FORMAT, "version": CELL_VERSION, "id": cell.id, "name": cell.name,
                      "values": cell.values, "config": cell.config, "model_sha": cell.model_sha,
                      "engine": cell.engine, "files": {f: sha256_file(tmp / f) for f in CHECKED_FILES},
                      "episodes": sum(len(eps) for per in ev["results"].values() for eps in per),
                      "written_by": socket.gethostname(), "wall_seconds": ev["config"]["wall_seconds"], **info}
            record = json.loads(json.dumps(record, default=str))
            record["record_sha256"] = _record_sha(record)
            (tmp / "cell.json").write_text(json.dumps(record, indent=1))
        except OSError as e:
            shutil.rmtree(tmp, ignore_errors=True)
            raise io_error(tmp, "cannot write the cell", e) from None
        except BaseException:  # Ctrl-C mid-write: no half-written folder is left behind
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        try:
            os.rename(tmp, final)  # atomic; fails if another writer got there first
        except OSError:
            shutil.rmtree(tmp, ignore_errors=True)
            return False
        return True


def _writer_alive(name: str) -> bool:
    """Whether the writer of the temporary cell folder ``name`` (.tmp-NAME.PID@HOST) may
    still be at work: another host's is assumed to be; this host's while its PID lives."""
    head, _, host = name.rpartition("@")
    pid = head.rpartition(".")[2]
    if not pid.isdigit():
        return False  # not a name this store writes
    if host != socket.gethostname():
        return True
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return False
    except OSError:  # another user's process: alive
        return True
    return True


def _record_sha(record: dict[str, Any]) -> str:
    body = {k: v for k, v in record.items() if k != "record_sha256"}
    return hashlib.sha256(json.dumps(body, sort_keys=True).encode()).hexdigest()


def load_cell(folder: Path, expect_id: str | None = None) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """(cell.json record, episode rows) of a finished cell; SweepFileError naming the file
    for anything missing, truncated, altered or foreign."""
    path = folder / "cell.json"
    try:
        rec = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, ValueError) as e:
        raise SweepFileError(f"{path}: not a readable sweep cell record ({e})") from None
    if not isinstance(rec, dict) or rec.get("format") != CELL_FORMAT:
        raise SweepFileError(f"{path}: not a sweep cell record (format {rec.get('format') if isinstance(rec, dict) else None!r})")
    if rec.get("version") != CELL_VERSION:
        raise SweepFileError(f"{path}: cell format version {rec.get('version')!r}, this mako reads {CELL_VERSION}")
    if rec.get("record_sha256") != _record_sha(rec):
        raise SweepFileError(f"{path}: checksum mismatch (altered or truncated)")
    if expect_id is not None and rec.get("id") != expect_id:
        raise SweepFileError(f"{path}: holds cell {rec.get('id')!r}, expected {expect_id}")
    files = rec.get("files")
    if not isinstance(files, dict) or set(files) != set(CHECKED_FILES):
        raise SweepFileError(f"{path}: no checksums of {', '.join(CHECKED_FILES)}")
    for f, want in files.items():
        try:
            got = sha256_file(folder / f)
        except MakoIOError as e:
            raise SweepFileError(f"{folder / f}: missing or unreadable ({e})") from None
        if got != want:
            raise SweepFileError(f"{folder / f}: checksum mismatch (altered or truncated)")
    rows = json.loads((folder / "episodes.json").read_text())
    if not isinstance(rows, list) or len(rows) != rec.get("episodes"):
        raise SweepFileError(f"{folder / 'episodes.json'}: {len(rows)} episodes, the record says {rec.get('episodes')}")
    return rec, rows
