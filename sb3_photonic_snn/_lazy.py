"""Public names of a package that load their module on first use (PEP 562), so that importing the
package loads nothing heavy."""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Any


def lazy_names(package: str, public: dict[str, str], namespace: dict[str, Any]) -> tuple[Callable, Callable]:
    """``(__getattr__, __dir__)`` for ``package``: each name of ``public`` (name -> module) is looked up
    in its module when first asked for; ``namespace`` is the package's ``globals()``."""

    def getattr_(name: str) -> Any:
        if name in public:
            return getattr(importlib.import_module(public[name]), name)
        raise AttributeError(f"module {package!r} has no attribute {name!r}")

    def dir_() -> list[str]:
        return sorted([*namespace, *public])

    return getattr_, dir_
