"""Optional dependencies: the extras of ``setup.py`` and a clear error when one is missing.

The core, the nodes and the log tools need only numpy, scipy, PyYAML and the mcap libraries.
Plots (``plots``: matplotlib), sweeps (``sweep``: pyarrow, dask, distributed), the Gymnasium
environments (``gym``) and the live view (``view``) are extras; the quick start installs them
all. A module that needs one asks for it here, so a missing one says which extra brings it.
"""
from __future__ import annotations

import importlib
from types import ModuleType

__all__ = ['MissingExtra', 'require']


class MissingExtra(ImportError, ValueError):
    """An optional dependency is not installed; the message names the extra that brings it
    (a ``ValueError`` too, so the command-line tools report it in one line)."""


def require(module: str, extra: str, needed_for: str) -> ModuleType:
    """Import ``module``, or raise :class:`MissingExtra` naming ``extra`` and what needed
    it."""
    try:
        return importlib.import_module(module)
    except ImportError:
        raise MissingExtra(f'{needed_for} needs {module.split(".")[0]}, of the extra '
                           f'bd_ros[{extra}]: pip install "bd_ros[{extra}]" (the quick start '
                           f'installs it)') from None
