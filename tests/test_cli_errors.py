"""The command line on bad input: usage errors exit 2 with one line, I/O problems exit 1
with the path, never a traceback; existing results are not overwritten without --force."""

import subprocess
import sys

import pytest

pytestmark = pytest.mark.slow  # one `mako` process per case (make test-fast leaves them out)

BAD = [
    (["eval", "grn", "--settings", "abc"], 2, "--settings"),
    (["eval", "grn", "--settings", "1,2,3"], 2, "--settings"),
    (["eval", "grn", "--episodes", "0"], 2, "--episodes"),
    (["eval", "grn", "--steps", "-5"], 2, "--steps"),
    (["eval", "grn", "--threads", "-1"], 2, "--threads"),
    (["eval", "grn", "--seed", "-1"], 2, "--seed"),
    (["eval", "grn", "--seed", "x"], 2, "--seed"),
    (["eval", "grn", "--config", "/nonexistent/cfg.toml"], 2, "cfg.toml"),
    (["eval", "nosuch"], 2, "nosuch"),
    (["eval", "grn", "--methods", "mako,bogus"], 2, "bogus"),
    (["eval", "grn", "--solver", "osqp"], 2, "--solver"),
    (["dataset", "grn", "--out", "x.npz", "--train-windows", "0"], 2, "--train-windows"),
    (["simulate", "grn", "--steps", "0"], 2, "--steps"),
]


def run(args, cwd=None):
    return subprocess.run([sys.executable, "-m", "mako_rs", *args], capture_output=True, text=True, cwd=cwd,
                          timeout=300, check=False)


@pytest.mark.parametrize("args,code,mention", BAD, ids=[" ".join(a[0][1:]) for a in BAD])
def test_bad_values_exit_2_with_one_line(args, code, mention, tmp_path):
    r = run([*args, "--out", str(tmp_path / "o")] if args[0] == "eval" else args, cwd=tmp_path)
    assert r.returncode == code, r.stderr
    assert "Traceback" not in r.stderr
    assert mention in r.stderr
    assert len([ln for ln in r.stderr.splitlines() if "error" in ln]) == 1, r.stderr


def test_io_problems_and_existing_results(tmp_path):
    afile = tmp_path / "afile"
    afile.write_text("")
    quick = ["eval", "grn", "--episodes", "1", "--settings", "3,3", "--steps", "5", "--no-plots", "--no-progress"]
    r = run([*quick, "--out", str(afile)])
    assert r.returncode == 2 and "not a directory" in r.stderr and "Traceback" not in r.stderr
    bad = tmp_path / "bad.json"
    bad.write_text("{oops")
    r = run([*quick, "--config", str(bad), "--out", str(tmp_path / "o")])
    assert r.returncode == 2 and "bad.json" in r.stderr and "Traceback" not in r.stderr
    (tmp_path / "ro").mkdir()
    (tmp_path / "ro").chmod(0o500)
    r = run([*quick, "--out", str(tmp_path / "ro" / "sub")])
    if r.returncode != 0:  # root can write anywhere; then this case does not apply
        assert r.returncode == 1 and "ro" in r.stderr and "Traceback" not in r.stderr
    out = tmp_path / "res"
    assert run([*quick, "--out", str(out)]).returncode == 0
    r = run([*quick, "--out", str(out)])
    assert r.returncode == 2 and "--force" in r.stderr
    assert run([*quick, "--out", str(out), "--force"]).returncode == 0


def test_a_missing_model_file_is_an_io_error_exit_1(tmp_path):
    r = run(["eval", "cartpole", "--mako-model", "/nonexistent.safetensors", "--out", str(tmp_path / "o")])
    assert r.returncode == 1, r.stderr
    assert "Traceback" not in r.stderr and "/nonexistent.safetensors" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1, r.stderr


@pytest.mark.parametrize("args", [["eval", "grn", "--episode", "1"], ["tune", "m.safetensors", "--epis", "1"],
                                  ["sweep", "s.toml", "--work", "2"], ["dataset", "grn", "--out", "x.npz", "--ou", "y"]])
def test_abbreviated_options_are_refused(args, tmp_path):
    """Each would otherwise be taken as --episodes, --episodes, --workers, --out."""
    for f in ("m.safetensors", "s.toml"):
        (tmp_path / f).write_text("")
    r = run(args, cwd=tmp_path)
    assert r.returncode == 2, r.stderr
    assert f"mako {args[0]}: error: unrecognized arguments: {' '.join(args[-2:])}" in r.stderr, r.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.safetensors", "s.toml"]  # nothing ran


@pytest.mark.parametrize("args", [["eval", "grn", "--settings", "abc"], ["eval", "grn", "--episodes", "0"],
                                  ["nosuch"], [], ["simulate", "grn", "--steps", "x"]])
def test_a_usage_error_is_one_line_and_a_pointer_to_help(args, tmp_path):
    r = run(args, cwd=tmp_path)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 2 and ": error: " in lines[0] and "usage:" not in r.stderr, r.stderr
    prog = "mako" if len(args) < 2 else f"mako {args[0]}"
    assert lines[1] == f"(see '{prog} --help')"
