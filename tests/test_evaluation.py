"""The evaluation harness and the `mako` CLI, on a linearized cartpole model."""

import csv
import json

import mako_rs as mk
import numpy as np
import pytest
from mako_rs import exceptions as ex
from mako_rs.cli import main
from mako_rs.evaluation import EvalConfig, OutOfTrainingRangeWarning, evaluate, summarize
from mako_rs.report import write_results
from model_factory import linear_cartpole_model


@pytest.fixture(scope="module")
def lin_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("m")
    linear_cartpole_model(d / "lin.safetensors")
    linear_cartpole_model(d / "lin_desko.safetensors", kind="desko")
    return d


@pytest.fixture(scope="module")
def lin_path(lin_dir):
    return str(lin_dir / "lin.safetensors")


@pytest.fixture(scope="module")
def lin_desko(lin_dir):
    return str(lin_dir / "lin_desko.safetensors")


def _cfg(lin_path, **kw):
    base = {"system": "cartpole", "methods": ("mako", "mako_robust", "mako_frozen", "desko"),
                "settings": ((0.1, 0.5), (0.15, 0.75)), "episodes": 2, "steps": 40,
                "models": {"mako": lin_path,
                           "desko": lin_path.replace("lin.safetensors", "lin_desko.safetensors")}}
    base.update(kw)
    return EvalConfig(**base)


@pytest.mark.slow
def test_evaluate_and_report(lin_path, lin_desko, tmp_path):
    ev = evaluate(_cfg(lin_path), progress=False)
    # the same initial states for every method
    for m in ev["results"]:
        for si in range(2):
            for e, ep in enumerate(ev["results"][m][si]):
                np.testing.assert_array_equal(ep["states"][0], ev["x0"][e])
    rows = summarize(ev)
    assert len(rows) == 8 and all(r["termination_rate"] == 0.0 for r in rows)
    report = write_results(ev, tmp_path / "out")
    text = report.read_text()
    assert "| m_p=0.1, l=0.5 |" in text and "MAKO-Robust" in text
    for f in ("config.json", "summary.csv", "episodes.csv", "episodes.json", "trajectories.npz",
              "stage_costs.png", "cumulative_costs.png", "inputs.png"):
        assert (tmp_path / "out" / f).stat().st_size > 0, f
    with open(tmp_path / "out" / "episodes.csv") as f:
        eps = list(csv.DictReader(f))
    assert len(eps) == 4 * 2 * 2
    cfg = json.loads((tmp_path / "out" / "config.json").read_text())
    assert cfg["config"]["seed"] == 0 and "controllers" in cfg["config"]


def test_evaluation_reproducible(lin_path):
    a = evaluate(_cfg(lin_path, methods=("mako_robust",)), progress=False)
    b = evaluate(_cfg(lin_path, methods=("mako_robust",), threads=1), progress=False)
    for ea, eb in zip(a["results"]["mako_robust"][1], b["results"]["mako_robust"][1]):
        assert ea["total_cost"] == eb["total_cost"]


def test_unknown_method_and_system(lin_path):
    with pytest.raises(ex.UnknownMethodError, match="mako, mako_robust, mako_frozen, desko"):
        evaluate(_cfg(lin_path, methods=("mpc_magic",)), progress=False)
    with pytest.raises(ex.UnknownSystemError, match="cartpole, grn, reactor_separator"):
        evaluate(_cfg(lin_path, system="pendulum"), progress=False)


def test_out_of_range_setting_warns(lin_path):
    with pytest.warns(OutOfTrainingRangeWarning):
        ev = evaluate(_cfg(lin_path, methods=("mako",), settings=((0.5, 1.5),), episodes=1), progress=False)
    assert len(ev["results"]["mako"][0]) == 1


def test_cli_eval(lin_path, lin_desko, tmp_path, capsys):
    rc = main(["eval", "cartpole", "--methods", "mako_robust,desko", "--episodes", "1", "--steps", "20",
               "--settings", "0.1,0.5", "--mako-model", lin_path, "--desko-model", lin_desko,
               "--out", str(tmp_path / "cli"), "--no-progress", "--no-plots"])
    assert rc == 0
    assert (tmp_path / "cli" / "report.md").exists()
    assert "report written" in capsys.readouterr().out
    rc = main(["eval", "cartpole", "--methods", "bogus", "--mako-model", lin_path, "--out", str(tmp_path / "x")])
    assert rc == 2
    assert "valid methods are" in capsys.readouterr().err


def test_cli_config_file(lin_path, tmp_path):
    cfgfile = tmp_path / "eval.toml"
    cfgfile.write_text(f'methods = ["mako_frozen"]\nepisodes = 1\nsteps = 10\nsettings = [[0.05, 0.25]]\n'
                       f'[models]\nmako = "{lin_path}"\n')
    assert main(["eval", "cartpole", "--config", str(cfgfile), "--out", str(tmp_path / "c"),
                 "--no-progress", "--no-plots"]) == 0
    with open(tmp_path / "c" / "summary.csv") as f:
        rows = list(csv.DictReader(f))
    assert [r["method"] for r in rows] == ["mako_frozen"]


def test_cli_dataset(tmp_path, capsys):
    out = tmp_path / "d.npz"
    assert main(["dataset", "grn", "--out", str(out), "--tasks", "2", "--train-windows", "100",
                 "--val-windows", "10", "--test-windows", "10"]) == 0
    assert "windows/s" in capsys.readouterr().out
    assert mk.load_dataset(out)["train_windows"].shape == (200,)


def test_several_models_per_kind_are_all_evaluated(lin_path, tmp_path):
    ev = evaluate(_cfg(lin_path, methods=("mako_frozen",), models={"mako": [lin_path, lin_path]}),
                  progress=False)
    eps = ev["results"]["mako_frozen"][0]
    assert len(eps) == 2 * 2 and [e["model"] for e in eps] == [0, 0, 1, 1]
    assert eps[0]["total_cost"] == eps[2]["total_cost"]  # same model file, same initial states
    assert len(ev["models"]["mako"]["all"]) == 2
    report = write_results(ev, tmp_path / "seeds", plots=False)
    assert report.read_text().count("`mako` (seed") == 2
    with pytest.raises(ex.ConfigError, match="desko"):
        evaluate(_cfg(lin_path, methods=("mako",), models={"mako": [mk.pretrained_path("cartpole", "desko")]}),
                 progress=False)
