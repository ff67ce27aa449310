"""Exceptions raised by mako. Every error is a :class:`MakoError`; the subclasses say what
kind of input was wrong. The classes are defined by the Rust extension and re-exported here."""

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
