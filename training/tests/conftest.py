"""Fixtures: a small synthetic dataset shared by the tests."""

from __future__ import annotations

from pathlib import Path

import pytest
from mako_synthetic import make_linear_dataset


@pytest.fixture(scope="session")
def linear_npz(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_linear_dataset(tmp_path_factory.mktemp("data") / "linear.npz")
