"""Type stubs of the Rust extension (crates/mako-py)."""

from typing import Any, TypeAlias, final

import numpy as np
from numpy.typing import NDArray
from typing_extensions import Self

__all__ = [
    "MAX_HORIZON",
    "SYSTEMS",
    "WINDOW",
    "CancelToken",
    "ConfigError",
    "Controller",
    "ControllerConfig",
    "InvalidParameterError",
    "KoopmanModel",
    "MakoError",
    "MakoIOError",
    "ModelFormatError",
    "NonFiniteError",
    "Plant",
    "ShapeError",
    "SolverError",
    "UnknownSystemError",
    "__version__",
    "adapt",
    "collect_episode",
    "controller_option_defaults",
    "derive_seed",
    "generate_dataset",
    "index_episodes",
    "kernel_path",
    "mpc_option_names",
    "replay_prediction_error",
    "resolve_system_spec",
    "run_batch",
    "sample_initial_state",
    "solve_mpc",
    "system_info",
    "system_spec",
]

@final
class CancelToken:
    def __new__(cls) -> Self: ...
    def cancel(self) -> None: ...
    @property
    def cancelled(self) -> bool: ...

__version__: str
"""The version of the package and its engine.

Examples:
    ```python
    import mako_rs as mk

    print(mk.__version__)
    ```
"""
SYSTEMS: list[str]
WINDOW: int
MAX_HORIZON: int

def kernel_path() -> str: ...

class MakoError(Exception):
    """The base class of every error mako raises."""

class UnknownSystemError(MakoError):
    """No such system (not a shipped plant's name)."""

class ShapeError(MakoError):
    """An array of the wrong shape or length."""

class NonFiniteError(MakoError):
    """NaN or inf in an array."""

class InvalidParameterError(MakoError):
    """A number outside its range (α, ε_w, ε_v, weights, e_w, θ, seeds; NaN included)."""

class ConfigError(MakoError):
    """A bad name, choice, size, count or type (an unknown option or terminal mode, a horizon of 0)."""

class ModelFormatError(MakoError):
    """A model file that cannot be used (docs/model_format.md: shapes, dtypes, metadata, version)."""

class SolverError(MakoError):
    """A solver could not be set up."""

class MakoIOError(MakoError, OSError):
    """A file that cannot be read or written; also an ``OSError``."""

_F64: TypeAlias = NDArray[np.float64]

@final
class Plant:
    def __new__(cls, system: str, params: _F64 | None = None, noise: bool = False, seed: int = 0,
                masscart: float = 1.4, theta_threshold_deg: float = 20.0) -> Self: ...
    system: str
    n: int
    m: int
    params: _F64
    noise: bool
    def set_params(self, params: _F64) -> None: ...
    def reseed(self, seed: int) -> None: ...
    def step(self, x: _F64, u: _F64) -> _F64: ...
    def simulate(self, x0: _F64, us: _F64) -> _F64: ...
    def stage_cost(self, x: _F64, terminating: bool = False) -> float: ...
    def terminated(self, x: _F64) -> bool: ...

def system_info(system: str) -> dict[str, Any]: ...
def sample_initial_state(system: str, seed: int) -> _F64: ...
def derive_seed(seed: int, stream: str, index: int) -> int: ...
def generate_dataset(system: str, num_tasks: int | None = None, train_windows: int = 50000,
                     val_windows: int = 5000, test_windows: int = 5000, seed: int = 0,
                     noise: bool = True, task_params: _F64 | None = None, masscart: float = 1.4,
                     theta_threshold_deg: float = 20.0, progress: bool = True) -> dict[str, Any]: ...

def index_episodes(x: _F64, u: _F64, episode_start: list[int], episode_task: list[int],
                   episode_split: list[int], take: list[int] | None = None) -> dict[str, Any]: ...

@final
class KoopmanModel:
    @staticmethod
    def load(path: str) -> KoopmanModel: ...
    @staticmethod
    def from_bytes(data: bytes, label: str = "<bytes>") -> KoopmanModel: ...
    n: int
    m: int
    h: int
    num_tasks: int
    system: str
    kind: str
    path: str
    encoder_widths: list[int]
    metadata: dict[str, str]
    spec: str | None
    x_mean: _F64
    x_std: _F64
    u_mean: _F64
    u_std: _F64
    def encode_rows(self, x: _F64) -> _F64: ...
    def encode_normalized_rows(self, x: _F64) -> _F64: ...
    def mean_operators(self) -> tuple[_F64, _F64, _F64]: ...
    def task_operators(self) -> tuple[_F64, _F64, _F64]: ...
    def lifted_operators(self) -> tuple[_F64, _F64, _F64] | None: ...
    def predict(self, task: int, xbar0: _F64, ubar: _F64) -> _F64: ...

@final
class ControllerConfig:
    def __new__(cls, system: str, adaptation: str = "robust", *, spec: str | None = None,
                 alpha: float | None = None,
                 noise_set: str | None = None, eps_w: float | None = None, eps_v: float | None = None,
                 q: list[float] | None = None, r: list[float] | None = None, horizon: int | None = None,
                 terminal: str | None = None, terminal_components: str | None = None,
                 end_weight: float | None = None, penalize_first_move: bool | None = None,
                 max_iter: int | None = None, carry_over: bool | None = None,
                 solver: str | None = None, as_max_iter: int | None = None,
                 infeasibility_shortcut: bool | None = None, input_weight: float | None = None,
                 guard: bool | None = None, guard_margin: float | None = None,
                 guard_window: float | None = None, tol_gap: float | None = None,
                 tol_feas: float | None = None, forgetting: float | None = None,
                 prior_samples: float | None = None, prior_ridge: float | None = None,
                 covariance_reset: float | None = None, leakage: float | None = None,
                 rls_q: list[float] | None = None, checkpoint: bool | None = None,
                 region_low: list[float] | None = None, region_high: list[float] | None = None,
                 region_margin: float | None = None, excitation: float | None = None,
                 input_cost: list[float] | None = None, x_low: list[float] | None = None,
                 x_high: list[float] | None = None, du_max: list[float] | None = None,
                 state_constraints: str | None = None, constraint_weight: float | None = None,
                 stay_in_data: bool | None = None, estimator: str | None = None,
                 measurement_std: list[float] | None = None, process_noise_scale: float | None = None,
                 adapt_on: str | None = None, terminal_cost: str | None = None) -> Self: ...
    def to_dict(self) -> dict[str, Any]: ...

@final
class Controller:
    def __new__(cls, model: KoopmanModel, config: ControllerConfig) -> Self: ...
    def reset(self, reset_operators: bool = False) -> None: ...
    def step(self, x: _F64) -> _F64: ...
    @property
    def estimate(self) -> _F64 | None: ...
    last_step: dict[str, Any] | None
    checkpoint_restores: int
    @property
    def riccati_weight(self) -> _F64 | None: ...
    riccati_fallbacks: int
    def operators(self) -> tuple[_F64, _F64, _F64]: ...
    def plan(self) -> _F64: ...

def adapt(a: _F64, b: _F64, c: _F64, g_prev: _F64, u_prev: _F64, g_next: _F64, x_next: _F64, alpha: float,
          law: str = "nominal", noise_set: str = "ball", eps_w: float = 0.0,
          eps_v: float = 0.0) -> tuple[_F64, _F64, _F64, dict[str, Any]]: ...
# The keyword options of ControllerConfig and solve_mpc are the core's option table
# (crates/mako-core/src/options.rs; tests/test_options_layers.py checks these lists against
# it); None or absent takes the default.
def solve_mpc(a: _F64, b: _F64, c: _F64, g0: _F64, r: _F64, q: list[float], rw: list[float],
              u_low: list[float], u_high: list[float], u_prev: _F64 | None = None, *,
              horizon: int | None = None, terminal: str | None = None,
              terminal_components: str | None = None, end_weight: float | None = None,
              penalize_first_move: bool | None = None, max_iter: int | None = None,
              solver: str | None = None, as_max_iter: int | None = None,
              infeasibility_shortcut: bool | None = None, tol_gap: float | None = None,
              tol_feas: float | None = None, input_cost: list[float] | None = None,
              x_low: list[float] | None = None, x_high: list[float] | None = None,
              du_max: list[float] | None = None, state_constraints: str | None = None,
              constraint_weight: float | None = None,
              terminal_cost: str | None = None) -> tuple[_F64, dict[str, Any]]: ...
def run_batch(plant: Any, controller: Any, jobs: list[tuple[_F64, _F64 | None, int, int, int]], seed: int = 0,
              noise: bool = True, masscart: float = 1.4, theta_threshold_deg: float = 20.0,
              threads: int | None = None,
              cancel: CancelToken | None = None, scenario: str | None = None,
              scale: list[float] | None = None) -> tuple[list[list[dict[str, Any]]], bool]: ...
def collect_episode(plant: Any, theta: _F64, inputs: _F64, rng: Any, who: str, check: Any,
                    stop: bool = False) -> _F64: ...
def replay_prediction_error(model: KoopmanModel, episodes: list[tuple[_F64, _F64]], tasks: list[int],
                            law: str, alpha: float, input_weight: float, noise_set: str, eps_w: float,
                            eps_v: float, horizon: int = ..., stride: int = 1, carry_over: bool = True,
                            max_steps: int | None = None) -> dict[str, Any]: ...
def resolve_system_spec(text: str) -> str: ...
def system_spec(name: str) -> str: ...
def controller_option_defaults() -> dict[str, Any]: ...
def mpc_option_names() -> list[str]: ...
