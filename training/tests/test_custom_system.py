"""Bring your own system: a version-2 dataset of a system that is not shipped trains from
the file alone (CLI without SYSTEM), and its model file carries the system's spec."""

from __future__ import annotations

import json
import math
from pathlib import Path

import mako_train as mt
import numpy as np
import pytest
import torch
from mako_synthetic import make_linear_dataset, toy_spec
from mako_train.cli import main as cli_main
from mako_train.data import DatasetFormatError, MakoDataset
from safetensors import safe_open

torch.set_num_threads(2)

N, M, P = 2, 1, 3  # toy_tank: 2 states, 1 input, 3 tasks with 3 parameters each
PARAMS = ["area", "outflow", "gain"]


@pytest.fixture(scope="module")
def toy_npz(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_linear_dataset(
        tmp_path_factory.mktemp("toy") / "toy_tank.npz",
        num_tasks=3,
        n=N,
        m=M,
        episodes=(4, 1, 1),
        length=40,
        seed=11,
        system="toy_tank",
        num_params=P,
        spec=toy_spec("toy_tank", N, M, PARAMS),
    )


def _arrays(path: Path) -> dict[str, np.ndarray]:
    with np.load(path) as z:
        return {k: z[k] for k in z.files}


# ------------------------------------------------------------------ config


def test_custom_presets_scale_with_the_dimensions() -> None:
    full = mt.preset("toy_tank", "full", n=2, m=1)
    assert full.mako.h == 64 and full.mako.hidden == (64, 64)  # p2(16·3) = 64
    assert full.mako.l2 == 1e-3 and (full.desko.h, full.desko.hidden) == (20, (256,))
    quick = mt.preset("toy_tank", "quick", n=2, m=1)
    assert (quick.mako.h, quick.mako.hidden, quick.epochs) == (64, (64, 64), 12)
    assert mt.preset("one", "full", n=1, m=1).mako.h == 32  # p2(32), the lower clamp
    big = mt.preset("big", "full", n=20, m=2)
    assert big.mako.h == 256 and big.mako.hidden == (256, 256) and big.desko.h == 40
    assert mt.preset("mid", "full", n=5, m=2).mako.h == 128  # p2(112)
    tiny = mt.preset("toy_tank", "tiny", n=2, m=1)
    assert (tiny.mako.h, tiny.mako.hidden, tiny.desko.h) == (16, (32, 32), 8)
    big_tiny = mt.preset("big", "tiny", n=20, m=2)
    assert (big_tiny.mako.h, big_tiny.mako.hidden, big_tiny.desko.h) == (64, (64, 64), 40)
    # the shipped systems keep their presets whatever dimensions are passed
    for system in mt.config.SYSTEMS:
        for name in mt.config.PRESETS:
            assert mt.preset(system, name, n=50, m=7) == mt.preset(system, name)
    assert mt.override(full, ["h=48"]).mako.h == 48


def test_system_names() -> None:
    with pytest.raises(ValueError, match="needs|scales"):
        mt.preset("toy_tank", "full")
    for bad in ("", "my tank", "a/b", "tank!"):
        with pytest.raises(ValueError, match="invalid system name"):
            mt.preset(bad, "full", n=2, m=1)
        with pytest.raises(ValueError, match="invalid system name"):
            mt.TrainConfig(system=bad)
    assert mt.TrainConfig(system="My-plant_2.v1").system == "My-plant_2.v1"


# ------------------------------------------------------------------ data


def test_version_2_dataset_reads_its_spec(toy_npz: Path, linear_npz: Path) -> None:
    ds = MakoDataset.load(toy_npz)
    assert (ds.format_version, ds.system, ds.n, ds.m, ds.num_tasks) == (2, "toy_tank", N, M, 3)
    assert ds.task_params.shape == (3, P) and ds.param_names == PARAMS
    assert ds.spec == toy_spec("toy_tank", N, M, PARAMS)
    assert ds.spec_json == str(_arrays(toy_npz)["spec"])
    v1 = MakoDataset.load(linear_npz)  # version 1 stays readable, without a spec
    assert v1.format_version == 1 and v1.spec is None and v1.spec_json is None
    assert v1.param_names is None


def _bad_cases(a: dict[str, np.ndarray]) -> list[tuple[str, dict[str, np.ndarray], str]]:
    spec = json.loads(str(a["spec"]))

    def with_spec(**changes: object) -> dict[str, np.ndarray]:
        return dict(a, spec=np.array(json.dumps({**spec, **changes})))

    no_spec = dict(a)
    del no_spec["spec"]
    return [
        ("not_json", dict(a, spec=np.array("{name: toy_tank")), "spec is not JSON"),
        ("not_object", dict(a, spec=np.array("[1, 2]")), "expected an object"),
        ("no_spec", no_spec, "missing key 'spec'"),
        ("no_dims", with_spec(state_dim=None), "state_dim"),
        ("state_dim", with_spec(state_dim=3), "state_dim=3"),
        ("input_dim", with_spec(input_dim=2), "input_dim=2"),
        ("name", with_spec(name="other_tank"), "'other_tank', but system is 'toy_tank'"),
        ("param_names", with_spec(param_names=["a", "b"]), "2 param_names"),
        ("bad_system", dict(a, system=np.array("toy tank")), "not a valid name"),
        ("params_1d", dict(a, task_params=a["task_params"][:, 0]), "task_params has shape"),
        ("params_p0", dict(a, task_params=a["task_params"][:, :0]), "p >= 1"),
        (
            "params_rows",
            dict(a, task_params=np.vstack([a["task_params"], a["task_params"][:1]])),
            "N=4 rows",
        ),
    ]


def test_bad_version_2_files_name_the_path(tmp_path: Path, toy_npz: Path) -> None:
    for tag, arrays, message in _bad_cases(_arrays(toy_npz)):
        path = tmp_path / f"{tag}.npz"
        np.savez(path, **arrays)
        with pytest.raises(DatasetFormatError) as err:
            MakoDataset.load(path)
        text = str(err.value)
        assert str(path) in text and message in text, (tag, text)


# ------------------------------------------------------------------ CLI and export


@pytest.mark.slow
def test_cli_trains_a_custom_system_from_its_dataset_alone(
    tmp_path: Path, toy_npz: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run"
    rc = cli_main(["--data", str(toy_npz), "--out", str(out), "--preset", "tiny", "--quiet"])
    assert rc == 0
    path = out / "toy_tank_mako.safetensors"
    assert path.exists() and (out / "toy_tank_mako.json").exists()
    with safe_open(str(path), framework="pt") as f:
        meta = f.metadata()
        shapes = {k: tuple(f.get_slice(k).get_shape()) for k in f.keys()}  # noqa: SIM118
    want = mt.preset("toy_tank", "tiny", n=N, m=M)
    assert meta["system"] == "toy_tank" and meta["kind"] == "mako"
    assert meta["spec"] == str(_arrays(toy_npz)["spec"])  # verbatim
    assert json.loads(meta["spec"])["name"] == "toy_tank"
    assert json.loads(meta["param_names"]) == PARAMS
    assert (meta["n"], meta["m"], meta["num_tasks"]) == (str(N), str(M), "3")
    assert meta["h"] == str(want.mako.h) == "16"
    assert json.loads(meta["encoder_widths"]) == [N, *want.mako.hidden, want.mako.h]
    assert np.asarray(json.loads(meta["task_params"])).shape == (3, P)
    rng_ = json.loads(meta["data_range"])  # the data's per-dimension range
    x, u = _arrays(toy_npz)["x"], _arrays(toy_npz)["u"]
    assert rng_ == {"x_min": x.min(0).tolist(), "x_max": x.max(0).tolist(), "u_min": u.min(0).tolist(),
                    "u_max": u.max(0).tolist()}
    cfg = json.loads(meta["config"])
    assert cfg["system"] == "toy_tank" and cfg["mako"]["l2"] == 1e-3
    assert shapes["operators.A"] == (3, 16, 16) and shapes["operators.C"] == (3, N, 16)
    model, _, _ = mt.load_model(path)
    assert (model.n, model.m, model.h) == (N, M, 16)

    # --print-config: from the dataset for a custom system; without it, a clear refusal
    capsys.readouterr()
    assert cli_main(["--data", str(toy_npz), "--preset", "full", "--print-config"]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["system"] == "toy_tank" and printed["mako"]["h"] == 64
    assert cli_main(["toy_tank", "--print-config"]) == 2
    assert "needs --data" in capsys.readouterr().err
    assert cli_main(["--print-config"]) == 2


def test_cli_system_mismatch_exits_2(
    tmp_path: Path, toy_npz: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run"
    argv = ["--data", str(toy_npz), "--out", str(out), "--preset", "tiny", "--quiet"]
    assert cli_main(["cartpole", *argv]) == 2
    err = capsys.readouterr().err
    assert "'toy_tank', not 'cartpole'" in err and str(toy_npz) in err
    assert not out.exists()
    bad = tmp_path / "bad.npz"
    np.savez(bad, **dict(_arrays(toy_npz), spec=np.array("nope")))
    assert cli_main(["--data", str(bad), "--out", str(out)]) == 1
    assert "spec is not JSON" in capsys.readouterr().err


def test_cli_refuses_abbreviated_options_on_one_line(capsys):
    """--dat is not --data (issue 20): one line and a pointer to --help, exit 2."""
    with pytest.raises(SystemExit) as e:
        cli_main(["--print-config", "--dat"])
    assert e.value.code == 2
    assert capsys.readouterr().err.splitlines() == ["mako-train: error: unrecognized arguments: --dat",
                                                    "(see 'mako-train --help')"]


def test_the_readme_says_how_many_steps_an_epoch_of_the_quick_preset_has():
    """README: "12 epochs of up to 400 steps ... ⌈W/b⌉ steps capped at 400, b = ⌈128/N⌉"
    (issue 20: a smaller dataset gets fewer steps per epoch)."""
    import re

    from mako_train.config import preset
    from mako_train.data import TaskBatchSampler, per_task_batch

    readme = (Path(__file__).resolve().parents[2] / "README.md").read_text()
    cap = int(re.search(r"quick preset \(12 epochs of up to (\d+) steps", readme).group(1))
    optim = preset("cartpole", "quick").optim
    assert cap == optim.max_steps_per_epoch and f"⌈{optim.batch_size}/N⌉" in readme
    rng = np.random.default_rng(0)
    b = per_task_batch(optim.batch_size, 10)
    for w, steps in ((50_000, cap), (2_000, math.ceil(2_000 / b))):
        windows = [np.arange(w), np.arange(w // 2)]  # the largest task counts
        assert TaskBatchSampler(windows, b, rng, optim.max_steps_per_epoch).steps_per_epoch == steps
    assert math.ceil(2_000 / b) < cap


def test_cli_on_a_full_disk_fails_in_one_line_naming_the_path(
    tmp_path: Path, toy_npz: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    """Before: it trained to the end, then a raw SafetensorError traceback ('No space left on
    device (os error 28)') that named no file."""
    from mako_train import export
    from safetensors import SafetensorError

    def full(*a: object, **k: object) -> None:
        raise SafetensorError("Error while serializing: IoError(Os { code: 28, kind: StorageFull, message: "
                              '"No space left on device" }) (os error 28)')

    monkeypatch.setattr(export, "save_file", full)
    out = tmp_path / "run"
    rc = cli_main(["--data", str(toy_npz), "--out", str(out), "--preset", "tiny", "--quiet", "--tune", "none",
                   "--choose", "none"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 1 and len(err) == 1, err
    assert str(out / "toy_tank_mako.safetensors") in err[0] and "No space left on device" in err[0]
    assert not list(out.glob("toy_tank_mako.*"))  # nothing half-written


def test_cli_warnings_are_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    import warnings


    cli_main(["--print-config", "cartpole"])  # installs the CLI's warning format
    warnings.warn_explicit("a warning", UserWarning, "somefile.py", 12)
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["mako-train: warning: a warning"]
