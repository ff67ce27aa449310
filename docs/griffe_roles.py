"""A griffe extension for the API reference: the docstrings use Sphinx roles
(:func:`x`, :class:`x`, :mod:`x`, :meth:`x`, :attr:`x`); Markdown has none. A role naming a
public name of ``mako_rs`` (one the reference renders) becomes a cross-reference, any other
an inline code span."""

from __future__ import annotations

import re
from typing import Any

import griffe

ROLE = re.compile(r":(?:func|class|mod|meth|attr|data|exc|obj):`(~?)([\w.]+)`")


class SphinxRoles(griffe.Extension):
    def __init__(self) -> None:
        super().__init__()
        self.public: set[str] | None = None

    def _public(self, obj: griffe.Object) -> set[str]:
        if self.public is None:
            try:
                root = obj.package
                names = root.exports if root.exports is not None else []
                self.public = {str(n) for n in names}
            except Exception:  # noqa: BLE001 - no package at hand: plain code spans
                return set()
        return self.public

    def _rewrite(self, obj: griffe.Object, text: str) -> str:
        public = self._public(obj)

        def repl(m: re.Match[str]) -> str:
            tilde, target = m.groups()
            short = target.rsplit(".", 1)[-1] if tilde else target
            name = target.removeprefix("mako_rs.")
            if name in public and "." not in name:
                return f"[`{short.removeprefix('mako_rs.')}`][mako_rs.{name}]"
            return f"`{short}`"

        return ROLE.sub(repl, text)

    def on_package(self, *, pkg: griffe.Module, **kwargs: Any) -> None:
        for obj in _walk(pkg):
            if obj.docstring is not None:
                obj.docstring.value = self._rewrite(pkg, obj.docstring.value)


def _walk(obj: Any, seen: set[int] | None = None) -> Any:
    seen = set() if seen is None else seen
    if id(obj) in seen or obj.is_alias:
        return
    seen.add(id(obj))
    yield obj
    for member in obj.members.values():
        if not member.is_alias:
            yield from _walk(member, seen)
