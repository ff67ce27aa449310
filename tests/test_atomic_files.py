"""The atomic writers of mako_rs._atomic in one process (the killed and concurrent
processes are tests/test_atomic_outputs.py and tests/test_output_faults.py): whole or
absent, no visible leftover, the mode a new file gets."""

from __future__ import annotations

import os

import pytest
from mako_rs._atomic import atomic_file
from mako_rs.report import write_csv


def test_write_csv_replaces_whole_and_leaves_nothing_visible_of_a_failed_or_killed_writer(tmp_path):
    target = tmp_path / "sweep.csv"
    write_csv(target, [{"a": 1, "b": 2}])
    old = target.read_text()
    # a killed writer's temporary file (hidden), and a writer that fails half-way
    (tmp_path / ".sweep.csv.tmp-dead1234.csv").write_text("a,b\n1,")

    class Bad:
        def __str__(self):
            raise RuntimeError("half-way")

    with pytest.raises(RuntimeError, match="half-way"):
        write_csv(target, [{"a": 3, "b": 4}, {"a": Bad(), "b": 5}])
    assert target.read_text() == old and sorted(p.name for p in tmp_path.iterdir()) == ["sweep.csv"]
    (tmp_path / ".sweep.csv.tmp-dead5678.csv").write_text("a,b\n")
    write_csv(target, [{"a": 3}, {"b": 4}])
    assert target.read_text().splitlines() == ["a,b", "3,", ",4"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sweep.csv"]
    (tmp_path / ".sweep.csv.tmp-dead9.csv").write_text("")
    write_csv(target, [])  # no rows: no new file, the leftover goes
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sweep.csv"]


def test_an_atomic_file_gets_a_new_files_mode_even_when_the_writer_makes_its_own(tmp_path):
    """mkstemp's file is 0600, and safetensors' save_file writes a new 0600 file in its
    place: the file put in place has the mode the umask gives (as open() would)."""
    old = os.umask(0o027)
    try:
        for remake in (False, True):
            target = tmp_path / f"m{remake}.bin"
            with atomic_file(target, suffix=".bin") as tmp:
                if remake:
                    tmp.unlink()
                    os.close(os.open(tmp, os.O_CREAT | os.O_WRONLY, 0o600))
                tmp.write_bytes(b"x")
            assert oct(target.stat().st_mode & 0o777) == oct(0o640), remake
    finally:
        os.umask(old)


def test_two_writers_probing_one_folder_at_once_both_find_it_writable(tmp_path):
    """The writable-folder probe had a fixed name: two writers of one --out probing its
    parent at once shared it, and the second unlink failed with ENOENT ("cannot write
    results: No such file or directory", seen in test_atomic_outputs' two-writer test)."""
    import threading

    from mako_rs._arrays import ensure_writable_dir

    errors: list[BaseException] = []

    def probe() -> None:
        for _ in range(2000):
            try:
                ensure_writable_dir(tmp_path)
            except OSError as e:
                errors.append(e)

    threads = [threading.Thread(target=probe) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []
    assert list(tmp_path.iterdir()) == []  # no probe left behind
