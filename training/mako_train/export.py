"""Export a trained model (docs/model_format.md) plus its training record and curves.

Files written next to each other by :func:`export_all`:
``{system}_{kind}.safetensors`` (the model), ``{system}_{kind}.json`` (training record:
config, seed, metrics, history, dataset summary) and ``{system}_{kind}.png`` (validation
and test prediction error per epoch, log y axis, paper Fig. 2 style). The model's metadata
carries the dataset's ``spec`` (format version 2) verbatim when it has one. Each file is
written under a temporary name and renamed into place, the model file last: a model file
that exists is a finished export, and an interrupted one leaves the earlier files whole.
"""

from __future__ import annotations

import contextlib
import dataclasses
import errno
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors import safe_open
from safetensors.torch import save_file

from . import __version__
from ._output import atomic_file, output_lock
from .config import TrainConfig, from_dict, to_dict
from .model import DeskoModel, KoopmanBase, build_model, linears
from .trainer import TrainResult

FORMAT = "mako-koopman"
FORMAT_VERSION = 1


class ModelExportError(ValueError):
    """The model cannot be written in the documented format (e.g. non-finite weights)."""


def _clean(obj: Any) -> Any:
    """JSON-safe copy: non-finite floats become null, numpy scalars/arrays become Python."""
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _clean(obj.tolist())
    if isinstance(obj, np.generic):
        return _clean(obj.item())
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    return obj


def _dumps(obj: Any) -> str:
    return json.dumps(_clean(obj), allow_nan=False, sort_keys=True)


def model_tensors(model: KoopmanBase, norm: dict[str, np.ndarray]) -> dict[str, torch.Tensor]:
    """The tensors of the format: encoder.{i}.*, operators.*, norm.*, and aux.* for DeSKO."""
    out: dict[str, torch.Tensor] = {}
    for i, layer in enumerate(linears(model.encoder)):
        out[f"encoder.{i}.weight"] = layer.weight.detach().cpu().float().contiguous()
        out[f"encoder.{i}.bias"] = layer.bias.detach().cpu().float().contiguous()
    out["operators.A"] = model.A.detach().cpu().float().contiguous()
    out["operators.B"] = model.B.detach().cpu().float().contiguous()
    out["operators.C"] = model.C.detach().cpu().float().contiguous()
    for k in ("x_mean", "x_std", "u_mean", "u_std"):
        out[f"norm.{k}"] = torch.as_tensor(np.asarray(norm[k], dtype=np.float64)).contiguous()
    if isinstance(model, DeskoModel):
        for i, layer in enumerate(linears(model.logsigma_encoder)):
            out[f"aux.logsigma_encoder.{i}.weight"] = (
                layer.weight.detach().cpu().float().contiguous()
            )
            out[f"aux.logsigma_encoder.{i}.bias"] = layer.bias.detach().cpu().float().contiguous()
        out["aux.log_alpha"] = model.log_alpha.detach().cpu().float().reshape(1).contiguous()
    return out


def model_metadata(result: TrainResult) -> dict[str, str]:
    model, cfg = result.model, result.config
    meta = {
        "format": FORMAT,
        "format_version": str(FORMAT_VERSION),
        "system": cfg.system,
        "kind": cfg.kind,
        "n": str(model.n),
        "m": str(model.m),
        "h": str(model.h),
        "num_tasks": str(model.num_tasks),
        "encoder_widths": json.dumps(model.encoder_widths()),
        "activation": "relu",
        "task_params": _dumps(result.task_params),
        "config": _dumps(to_dict(cfg)),
        "seed": str(cfg.seed),
        "metrics": _dumps(result.metrics),
        "history": _dumps(result.history),
        "dataset": _dumps(result.dataset),
        "created_by": f"mako_train {__version__}",
    }
    # a dataset of format version 2 describes its system: the file carries it verbatim
    # (the Rust loader checks its dims against n, m), so a user's own system needs no other
    # source to be controlled
    if result.spec_json is not None:
        meta["spec"] = result.spec_json
    if result.param_names:
        meta["param_names"] = json.dumps(result.param_names)
    if result.data_range is not None:
        meta["data_range"] = _dumps(result.data_range)
    return meta


def _checked_tensors(result: TrainResult, path: Path) -> dict[str, torch.Tensor]:
    tensors = model_tensors(result.model, result.norm)
    for name, t in tensors.items():
        if not bool(torch.isfinite(t).all()):
            raise ModelExportError(f"{path}: tensor {name} has non-finite values")
    for k in ("norm.x_std", "norm.u_std"):
        if not bool((tensors[k] > 0).all()):
            raise ModelExportError(f"{path}: {k} has a non-positive entry")
    return tensors


def _save_tensors(tensors: dict[str, torch.Tensor], tmp: Path, final: Path, metadata: dict[str, str]) -> None:
    """safetensors' ``save_file`` with its errors as an OSError naming the file being written
    (its own ``SafetensorError``, e.g. "No space left on device (os error 28)", names none)."""
    try:
        save_file(tensors, str(tmp), metadata=metadata)
    except OSError as e:
        raise OSError(e.errno, e.strerror or str(e), str(final)) from None
    except Exception as e:  # SafetensorError: not an OSError, and it carries only a message
        if type(e).__name__ != "SafetensorError":
            raise
        text = str(e)
        code = errno.ENOSPC if "os error 28" in text else errno.EIO
        raise OSError(code, f"cannot write the model file: {text}", str(final)) from None


def _named(final: Path, write: Any) -> None:
    """A write to a temporary file whose error names the file it stands for."""
    try:
        write()
    except OSError as e:
        raise OSError(e.errno, e.strerror or str(e), str(final)) from None


def save_model(result: TrainResult, path: str | Path) -> Path:
    """Write the model file; refuses non-finite weights or a non-positive std."""
    path = Path(path)
    tensors = _checked_tensors(result, path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_file(path, suffix=".safetensors") as tmp:
        _save_tensors(tensors, tmp, path, model_metadata(result))
    return path


def _record_text(result: TrainResult, model_path: str | Path | None) -> str:
    return json.dumps(training_record(result, model_path), indent=2, allow_nan=False)


def training_record(result: TrainResult, model_path: str | Path | None = None) -> dict[str, Any]:
    return _clean(
        {
            "format": "mako-training-record",
            "format_version": 1,
            "system": result.config.system,
            "kind": result.config.kind,
            "seed": result.config.seed,
            "model_file": str(model_path) if model_path else None,
            "config": to_dict(result.config),
            "metrics": result.metrics,
            "history": result.history,
            "dataset": result.dataset,
            "encoder_widths": result.model.encoder_widths(),
            "created_by": f"mako_train {__version__}",
        }
    )


def save_record(
    result: TrainResult, path: str | Path, model_path: str | Path | None = None
) -> Path:
    path = Path(path)
    text = _record_text(result, model_path)
    with atomic_file(path, suffix=".json") as tmp:
        tmp.write_text(text)
    return path


def plot_curves(history: dict[str, list[float]], path: str | Path, title: str = "") -> Path:
    """Validation and test prediction error per epoch, log y axis (paper Fig. 2 style)."""
    path = Path(path)
    with atomic_file(path, suffix=path.suffix) as tmp:
        _draw_curves(history, tmp, title)
    return path


def _draw_curves(history: dict[str, list[float]], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.0, 3.6), dpi=120)
    ep = history["epoch"]
    for key, label, style in (("val_pred", "validation", "-"), ("test_pred", "test", "--")):
        ys = [
            y if y is not None and math.isfinite(y) and y > 0 else float("nan")
            for y in history[key]
        ]
        ax.plot(ep, ys, style, label=label, marker="o" if len(ep) < 30 else None, markersize=3)
    ax.set_yscale("log")
    ax.set_xlabel("epoch")
    ax.set_ylabel("prediction error (window MSE, normalized)")
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def export_all(
    result: TrainResult, out_dir: str | Path, stem: str | None = None
) -> dict[str, Path]:
    """Write ``{stem}.safetensors``, ``{stem}.json``, ``{stem}.png`` into ``out_dir``: all
    three under temporary names first, then renamed into place, the model file last (an
    error before leaves the earlier files as they were; a model file that exists is a
    finished export), one writer of ``{stem}.*`` at a time."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    stem = stem or f"{result.config.system}_{result.config.kind}"
    paths = {"model": out_dir / f"{stem}.safetensors", "record": out_dir / f"{stem}.json",
             "curves": out_dir / f"{stem}.png"}
    tensors = _checked_tensors(result, paths["model"])  # a model that cannot be exported: no file written
    with output_lock(out_dir / stem, "training output"), contextlib.ExitStack() as files:
        # entered in this order, renamed in the reverse one: the model file last
        tmp = {k: files.enter_context(atomic_file(p, suffix=p.suffix)) for k, p in paths.items()}
        _save_tensors(tensors, tmp["model"], paths["model"], model_metadata(result))
        _named(paths["record"], lambda: tmp["record"].write_text(_record_text(result, paths["model"].name)))
        _named(paths["curves"], lambda: _draw_curves(
            result.history, tmp["curves"], f"{result.config.system} / {result.config.kind} (seed {result.config.seed})"))
    return paths


def load_model(path: str | Path) -> tuple[KoopmanBase, dict[str, str], dict[str, np.ndarray]]:
    """Read a model file back into torch: (model, metadata, norm). For tests and parity."""
    with safe_open(str(path), framework="pt") as f:
        meta = f.metadata() or {}
        tensors = {k: f.get_tensor(k) for k in f.keys()}  # noqa: SIM118 (not a dict)
    if meta.get("format") != FORMAT or meta.get("format_version") != str(FORMAT_VERSION):
        raise ValueError(f"{path}: not a {FORMAT} v{FORMAT_VERSION} file")
    # the architecture comes from the format's own metadata; the recorded config only
    # supplies what the format does not describe (DeSKO's log-σ clamp)
    cfg: TrainConfig = from_dict(json.loads(meta["config"]), strict=False)
    n, m, h, num_tasks = (int(meta[k]) for k in ("n", "m", "h", "num_tasks"))
    widths = json.loads(meta["encoder_widths"])
    kind = meta["kind"]
    mako_cfg = dataclasses.replace(cfg.mako, hidden=tuple(widths[1:-1]), h=h)
    desko_cfg = dataclasses.replace(cfg.desko, hidden=tuple(widths[1:-1]), h=h)
    model = build_model(kind, n, m, num_tasks, mako_cfg, desko_cfg)
    with torch.no_grad():
        for i, layer in enumerate(linears(model.encoder)):
            layer.weight.copy_(tensors[f"encoder.{i}.weight"])
            layer.bias.copy_(tensors[f"encoder.{i}.bias"])
        model.A.copy_(tensors["operators.A"])
        model.B.copy_(tensors["operators.B"])
        model.C.copy_(tensors["operators.C"])
        if isinstance(model, DeskoModel) and "aux.log_alpha" in tensors:
            for i, layer in enumerate(linears(model.logsigma_encoder)):
                layer.weight.copy_(tensors[f"aux.logsigma_encoder.{i}.weight"])
                layer.bias.copy_(tensors[f"aux.logsigma_encoder.{i}.bias"])
            model.log_alpha.copy_(tensors["aux.log_alpha"].reshape(()))
    norm = {k: tensors[f"norm.{k}"].numpy() for k in ("x_mean", "x_std", "u_mean", "u_std")}
    model.eval()
    return model, meta, norm
