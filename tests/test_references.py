"""Issue 28, item 4: one loader for every `module:object` reference (mako_rs._plant.load_reference).

`path/to/file.py:object`, `package.module:object` and the module alone (a plant's `SYSTEM`,
else a plant built from its `SPEC`, `step`, `reset`) resolve the same way wherever a
reference is taken: `resolve_system` / `EvalConfig(system=...)`, `run_episodes`, a sweep's
`system`, `mako eval --plant`, `mako tune --plant`, and a policy factory in
`EvalConfig.policies`. A missing file, module or attribute, or an error raised while the
user's module is imported, is one ConfigError line naming the reference (exit 2 on the
command line, never a traceback)."""

from __future__ import annotations

import subprocess
import sys
import textwrap
import uuid
from pathlib import Path

import mako_rs as mk
import pytest
from mako_rs._plant import load_reference, resolve_system, split_reference
from mako_rs.cli import main
from mako_rs.evaluation import EvalConfig, evaluate
from mako_rs.exceptions import ConfigError
from test_runner import toy_model

PLANT = """\
import numpy as np
import mako_rs as mk

SPEC = mk.SystemSpec("scalar_toy", state_dim=1, input_dim=1, u_low=-1.0, u_high=1.0, x_ref=[1.0], q=[1.0],
                     r=0.01, terminal="soft", param_names=["a", "b"])
SETTINGS = [(0.9, 0.4)]


def step(x, u, theta, rng):
    return np.array([theta[0] * x[0] + theta[1] * np.clip(u[0], -1, 1)])


def reset(theta, rng):
    return rng.uniform(-0.2, 0.2, size=1)


def cost(x, u):
    return float((x[0] - 1.0) ** 2)


tanks = mk.System(SPEC, step, reset, cost=cost, settings=SETTINGS, regulation_threshold=0.01)


def make_tanks():
    return tanks
"""

FILES = {
    "__init__.py": "",
    "plant.py": PLANT,
    "withsystem.py": "from .plant import tanks as SYSTEM\n",
    "policies.py": textwrap.dedent("""\
        import numpy as np


        class Hold:
            def step(self, x):
                return np.array([0.5])


        def hold(theta):
            return Hold()
        """),
    "broken.py": "x = 1\nraise RuntimeError('the plant table is missing')\n",
    "needs.py": "import mkref_not_installed_dependency\n",
    "syntax.py": "def f(:\n    pass\n",
}


@pytest.fixture
def pkg(tmp_path, monkeypatch):
    """A tiny package (a unique name per test) on sys.path: (its name, its folder)."""
    name = f"mkref_{uuid.uuid4().hex[:8]}"
    folder = tmp_path / name
    folder.mkdir()
    for fname, text in FILES.items():
        (folder / fname).write_text(text)
    monkeypatch.syspath_prepend(str(tmp_path))
    yield name, folder
    for mod in [m for m in sys.modules if m == name or m.startswith(name + ".")]:
        del sys.modules[mod]


# ------------------------------------------------------------------ the forms


@pytest.mark.parametrize("form", ["{pkg}.plant:tanks", "{pkg}.plant:make_tanks", "{pkg}.withsystem", "{pkg}.plant",
                                  "{dir}/plant.py:tanks", "{dir}/plant.py:make_tanks", "{dir}/plant.py"])
def test_every_form_resolves_to_the_plant(pkg, form):
    name, folder = pkg
    ref = form.format(pkg=name, dir=folder)
    s = resolve_system(ref)
    assert isinstance(s, mk.System) and s.name == "scalar_toy" and s.ref == ref
    assert s.settings.tolist() == [[0.9, 0.4]] and s.param_names == ("a", "b")


def test_split_reference():
    assert split_reference("pkg.mod:obj") == ("pkg.mod", "obj")
    assert split_reference("pkg.mod") == ("pkg.mod", "")
    assert split_reference("dir/plant.py:obj") == ("dir/plant.py", "obj")
    assert split_reference("C:\\plants\\tank.py") == ("C:\\plants\\tank.py", "")  # a drive is no separator
    assert split_reference("C:\\plants\\tank.py:obj") == ("C:\\plants\\tank.py", "obj")


def test_run_episodes_takes_module_references_for_the_plant_and_a_policy(pkg, tmp_path):
    name, _ = pkg
    model = mk.KoopmanModel.load(toy_model(tmp_path))
    ev = mk.run_episodes(f"{name}.plant:tanks", model, methods=("mako_frozen",),
                         policies={"hold": f"{name}.policies:hold"}, episodes=1, steps=5, progress=False)
    assert set(ev["results"]) == {"mako_frozen", "hold"}
    assert len(ev["results"]["hold"][0][0]["costs"]) == 5
    assert ev["config"]["plant"] == f"{name}.plant:tanks"


@pytest.mark.parametrize("form", ["{pkg}.policies:hold", "{dir}/policies.py:hold"])
def test_a_policy_factory_by_reference(pkg, form):
    name, folder = pkg
    cfg = EvalConfig(system=f"{name}.plant:tanks", methods=("hold",), policies={"hold": form.format(pkg=name, dir=folder)},
                     episodes=1, steps=4)
    ev = evaluate(cfg, progress=False)
    assert ev["results"]["hold"][0][0]["inputs"].ravel().tolist() == [0.5] * 4


def test_a_sweep_takes_a_module_reference(pkg, tmp_path):
    from mako_rs.sweep import sweep as run_sweep

    name, _ = pkg
    spec = {"name": "ref", "eval": {"system": f"{name}.plant:tanks", "methods": ["mako_frozen"], "episodes": 1,
                                    "steps": 5, "models": {"mako": str(toy_model(tmp_path))}},
            "grid": {"alpha": [1.5]}}
    res = run_sweep(spec, tmp_path / "sweep", workers=1, progress=False, plots=False)
    assert res["cells"] == 1 and res["ran"] == 1 and not res["unfinished"]


def test_mako_eval_and_tune_take_module_references(pkg, tmp_path, capsys):
    name, _ = pkg
    model = toy_model(tmp_path)
    out = tmp_path / "res"
    assert main(["eval", "--plant", f"{name}.plant:tanks", "--mako-model", str(model), "--methods", "mako_frozen",
                 "--episodes", "1", "--steps", "5", "--out", str(out), "--no-plots", "--no-progress"]) == 0
    assert (out / "report.md").is_file()
    for ref in (f"{name}.plant", f"{name}.plant:tanks", f"{name}.withsystem"):
        assert main(["tune", str(model), "--plant", ref, "--episodes", "1", "--steps", "10", "--no-write",
                     "--no-progress"]) == 0, ref
        assert "chosen" in capsys.readouterr().out


# ------------------------------------------------------------------ the errors

ERRORS = [
    ("{pkg}.nosuch:tanks", "no module named '{pkg}.nosuch'"),
    ("mkref_absent_package.plant:tanks", "no module named 'mkref_absent_package'"),
    ("{pkg}.plant:tank", "{pkg}.plant has no attribute 'tank' (did you mean tanks?)"),
    ("{dir}/plant.py:tank", "plant.py has no attribute 'tank'"),
    ("{dir}/missing.py:tanks", "no such file"),
    ("{pkg}.broken:x", "importing {pkg}.broken failed: RuntimeError: the plant table is missing ("),
    ("{dir}/broken.py:x", "failed: RuntimeError: the plant table is missing ("),
    ("{pkg}.needs:x", "failed: ModuleNotFoundError: No module named 'mkref_not_installed_dependency' ("),
    ("{pkg}.syntax:x", "failed: SyntaxError: "),
    ("{pkg}.plant:", "expected 'package.module:object'"),
]


def _ref(pkg, form):
    name, folder = pkg
    return form.format(pkg=name, dir=folder)


@pytest.mark.parametrize("form,words", ERRORS, ids=[f for f, _ in ERRORS])
def test_a_bad_reference_is_one_line_naming_it(pkg, form, words):
    ref, words = _ref(pkg, form), _ref(pkg, words)
    with pytest.raises(ConfigError) as e:
        resolve_system(ref)
    msg = str(e.value)
    assert msg.startswith(f"system {ref!r}: ") and words in msg and "\n" not in msg, msg
    with pytest.raises(ConfigError) as e:  # a policy reference goes through the same loader
        evaluate(EvalConfig(system=f"{pkg[0]}.plant:tanks", methods=("p",), policies={"p": ref}, episodes=1, steps=2),
                 progress=False)
    assert str(e.value).startswith(f"policy 'p' {ref!r}: ") and words in str(e.value)


def test_an_import_error_keeps_the_users_exception_as_its_cause_and_names_the_line(pkg):
    with pytest.raises(ConfigError) as e:
        load_reference(f"{pkg[0]}.broken:x", "system")
    assert isinstance(e.value.__cause__, RuntimeError)
    assert "broken.py, line 2)" in str(e.value)


def test_a_policy_reference_must_name_a_callable(pkg):
    name, _ = pkg
    for ref, words in ((f"{name}.policies", "names a module"), (f"{name}.plant:SETTINGS", "is not callable")):
        with pytest.raises(ConfigError, match=words):
            evaluate(EvalConfig(system=f"{name}.plant:tanks", methods=("p",), policies={"p": ref}, episodes=1,
                                steps=2), progress=False)


def test_a_file_that_failed_to_import_is_loaded_again_once_fixed(tmp_path):
    plant = tmp_path / "fixme.py"
    plant.write_text("raise ValueError('not yet')\n")
    with pytest.raises(ConfigError, match="ValueError: not yet"):
        resolve_system(f"{plant}:tanks")
    plant.write_text(PLANT)
    assert resolve_system(f"{plant}:tanks").name == "scalar_toy"


@pytest.mark.parametrize("form,words", ERRORS, ids=[f for f, _ in ERRORS])
def test_the_command_line_says_a_bad_reference_in_one_line_exit_2(pkg, tmp_path, capsys, form, words):
    ref, words = _ref(pkg, form), _ref(pkg, words)
    model = str(toy_model(tmp_path))
    out = tmp_path / "never"
    assert main(["eval", "--plant", ref, "--mako-model", model, "--steps", "5", "--out", str(out),
                 "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"mako: error: system {ref!r}: ") and words in err and "\n" not in err, err
    assert not out.exists()
    assert main(["tune", model, "--plant", ref, "--no-write", "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"mako: error: --plant {ref!r}: ") and words in err and "\n" not in err, err


@pytest.mark.slow
def test_mako_tune_plant_typo_is_one_line_from_the_installed_command(pkg, tmp_path):
    """The issue's case, as a user runs it: the console script (whose sys.path lacks the
    current folder, which the command adds) from the folder that holds the package."""
    name, folder = pkg
    mako = Path(sys.executable).with_name("mako")
    if not mako.is_file():
        pytest.skip("no installed mako command beside this Python")
    model = str(toy_model(tmp_path))
    for ref, words in ((f"{folder}/plant.py:typo", f"{folder}/plant.py has no attribute 'typo'"),
                       (f"{name}.plant:typo", f"{name}.plant has no attribute 'typo'")):
        r = subprocess.run([str(mako), "tune", model, "--plant", ref, "--no-write"], cwd=tmp_path,
                           capture_output=True, text=True, timeout=120, check=False)
        assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
        assert r.stderr.strip() == f"mako: error: --plant {ref!r}: {words}", r.stderr
