"""Packages whose public names load on first use (PEP 562 module ``__getattr__``).

``robonet.envs`` and ``robonet.evaluation`` re-export names from submodules that import torch,
TorchRL and MuJoCo. Importing them eagerly made every command pay for those imports (seconds),
even ``robonet report`` or ``export``, which read files and draw. With :func:`lazy_exports` a
package's ``__init__`` names its exports and the submodule of each; ``from robonet.envs import
DesignSpace`` imports ``robonet.envs.design`` alone.
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable, Mapping
from typing import Any

__all__ = ["lazy_exports"]


def lazy_exports(package: str, exports: Mapping[str, str]) -> tuple[Callable[[str], Any], Callable[[], list[str]], list[str]]:
    """The ``__getattr__``, ``__dir__`` and ``__all__`` of ``package``, whose name ``n`` is
    ``package.<exports[n]>.n``, imported when first asked for and then kept in the package."""

    def __getattr__(name: str) -> Any:
        module = exports.get(name)
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(f"{package}.{module}"), name)
        setattr(sys.modules[package], name, value)   # looked up once
        return value

    def __dir__() -> list[str]:
        return sorted({*vars(sys.modules[package]), *exports})

    return __getattr__, __dir__, sorted(exports)
