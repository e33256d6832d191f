"""A package's names loaded from their modules on first use, so that a job's ``--help`` imports nothing heavy."""

from __future__ import annotations

import importlib

__all__ = ["lazy_getattr"]


def lazy_getattr(package: str, names: dict, namespace: dict):
    """The module-level ``__getattr__`` of ``package``: each name of ``names`` (name -> submodule) is imported from
    its submodule on first use and kept in ``namespace`` (the package's globals); any other name is tried as a
    submodule (``package.name`` reached as an attribute before its import), else AttributeError."""

    def __getattr__(name):
        if name in names:
            value = getattr(importlib.import_module(f".{names[name]}", package), name)
            namespace[name] = value
            return value
        try:
            return importlib.import_module(f".{name}", package)
        except ModuleNotFoundError:
            raise AttributeError(f"module {package!r} has no attribute {name!r}") from None

    return __getattr__
