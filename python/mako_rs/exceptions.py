"""Exceptions raised by mako. Every error is a :class:`MakoError`; the subclasses say what
kind of input was wrong, the same class whichever entry point meets it (``mk.adapt``,
``mk.solve_mpc``, ``mk.Controller``, ``mk.controller_config``, ``mk.SystemSpec``; the table
in tests/test_error_kinds.py):

- :class:`InvalidParameterError`: a number outside its range (α, ε_w, ε_v, weights, e_w, θ,
  seeds; NaN included);
- :class:`ConfigError`: a bad name, choice, size, count or type (an unknown option or
  terminal mode, a horizon of 0);
- :class:`ShapeError`: an array of the wrong length; :class:`NonFiniteError`: NaN or inf in
  an array; :class:`UnknownSystemError`: no such system;
- :class:`MakoIOError`: a file that cannot be read or written; also an ``OSError`` (one
  class, raised by Rust and Python alike).

The classes are defined by the Rust extension and re-exported here.

Examples:
    ```python
    import mako_rs as mk
    from mako_rs.exceptions import MakoError, UnknownSystemError

    try:
        mk.system_spec("no_such_plant")
    except UnknownSystemError as e:      # also a MakoError
        print(e)
    try:
        mk.Controller(mk.pretrained("grn"), alpha=3.0)   # 0 < alpha < 2
    except MakoError as e:
        print(type(e).__name__, e)       # InvalidParameterError ...
    ```
"""

from mako_rs._core import (
    ConfigError,
    InvalidParameterError,
    MakoError,
    MakoIOError,
    ModelFormatError,
    NonFiniteError,
    ShapeError,
    SolverError,
    UnknownSystemError,
)

__all__ = [
    "ConfigError",
    "DatasetError",
    "InvalidParameterError",
    "MakoError",
    "MakoIOError",
    "ModelFormatError",
    "NonFiniteError",
    "ShapeError",
    "SolverError",
    "UnknownMethodError",
    "UnknownSystemError",
]


class UnknownMethodError(ConfigError):
    """An evaluation method name that is not one of the known methods."""


class DatasetError(MakoError):
    """A file that is not a readable mako dataset (missing, foreign, truncated)."""
