"""What only the command-line tools share: :func:`override_values` (flags over a parameter
set) and :func:`reject_flags` (flags a kind of run cannot take). The helpers the nodes, the sweep and the view use too (``ArgumentParser``, ``one_line``,
``json_safe``, ``progress_bar``) are in :mod:`bd_ros.common`.
"""
from __future__ import annotations

import argparse
from typing import Any

__all__ = ['override_values', 'reject_flags']


def override_values(values: dict[str, Any], args: argparse.Namespace, flags: dict[str, str],
                    error: type[ValueError] = ValueError) -> None:
    """Put the value of each command-line flag given (``flags``: attribute of ``args`` ->
    dynamics_node parameter) into ``values``, checked by the parameter's declaration; a bad one
    raises ``error`` naming the flag (``values`` then holds the flags before it)."""
    from bd_ros import config
    specs = {s.name: s for s in config.DYNAMICS_PARAMS}
    for flag, name in flags.items():
        v = getattr(args, flag)
        if v is not None:
            try:
                values[name] = specs[name].check(v)
            except ValueError as exc:
                raise error(f'--{flag.replace("_", "-")}: {exc}') from None


def reject_flags(args: argparse.Namespace, names, message: str,
                 error: type[ValueError] = ValueError) -> None:
    """Raise ``error(message)`` for the first of the flags ``names`` (attributes of ``args``)
    that was given (a value, or a switch set), ``{flag}`` in ``message`` replaced by the
    flag's name (``--forcing-file``)."""
    for name in names:
        v = getattr(args, name, None)
        if v is not None and v is not False:
            raise error(message.replace('{flag}', f'--{name.replace("_", "-")}'))
