"""The progress bar of long work (tqdm when installed, else nothing)."""

from __future__ import annotations

from typing import Any


class _NullBar:
    def update(self, k: int) -> None: ...
    def close(self) -> None: ...


def progress_bar(total: int, desc: str, enabled: bool, unit: str = "run") -> Any:
    if not enabled:
        return _NullBar()
    try:
        from tqdm import tqdm  # lazy: tqdm is optional (no bar without it)

        return tqdm(total=total, desc=desc, unit=unit)
    except ImportError:
        return _NullBar()
