"""mako_train — PyTorch meta-training of MAKO Koopman models (and the DeSKO-style baseline).

Pipeline: :class:`MakoDataset` (.npz, docs/dataset_format.md) → :func:`train` →
:func:`export_all` (.safetensors per docs/model_format.md, .json record, .png curves).
"""

__version__ = "0.1.0"

from .config import DeskoConfig, MakoConfig, OptimConfig, TrainConfig, override, preset
from .data import Batch, DatasetFormatError, MakoDataset
from .export import export_all, load_model, save_model
from .model import DeskoModel, MakoModel, build_model
from .trainer import TrainResult, prediction_error, train

__all__ = [
    "Batch",
    "DatasetFormatError",
    "DeskoConfig",
    "DeskoModel",
    "MakoConfig",
    "MakoDataset",
    "MakoModel",
    "OptimConfig",
    "TrainConfig",
    "TrainResult",
    "__version__",
    "build_model",
    "export_all",
    "load_model",
    "override",
    "prediction_error",
    "preset",
    "save_model",
    "train",
]
