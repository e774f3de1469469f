"""Small helpers that the command-line tools, the nodes, the sweep, the view and the demo share.

They import nothing of the package (only the standard library, and tqdm when a bar is made), so
any module may use them:

- :class:`ArgumentParser`: argparse whose errors are one line (``prog: error: ...``), exit 2.
- :func:`one_line`: an exception as one line of text.
- :func:`json_safe`: values made JSON-safe (NaN and infinities become ``null``, numpy scalars
  plain Python).
- :func:`progress_bar`: a tqdm bar on stderr, quiet when asked.
"""
from __future__ import annotations

import argparse
import math
import sys
from typing import Any

__all__ = ['ArgumentParser', 'one_line', 'json_safe', 'progress_bar']


class ArgumentParser(argparse.ArgumentParser):
    """argparse with one-line errors: ``prog: error: message (see prog --help)``, exit 2."""

    def error(self, message: str):
        self.exit(2, f'{self.prog}: error: {message} (see {self.prog} --help)\n')


def one_line(exc: BaseException) -> str:
    """The exception's message on one line (its type name if it has none)."""
    return ' '.join(str(exc).split()) or type(exc).__name__


def json_safe(v: Any) -> Any:
    """``v`` with NaN/infinite floats as ``None``, numpy scalars and arrays as Python values,
    tuples as lists (dict keys kept)."""
    if isinstance(v, dict):
        return {k: json_safe(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [json_safe(x) for x in v]
    if hasattr(v, 'tolist') and type(v).__module__ == 'numpy':    # numpy scalar or array
        return json_safe(v.tolist())
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    return v


def progress_bar(total: float, desc: str, disable: bool = False, unit: str = 'it'):
    """A ``tqdm`` progress bar on stderr (``update(n)``, ``close()``; a context manager).

    ``disable`` silences it (``--quiet``, JSON output piped somewhere); on a stream that is not
    a terminal tqdm still writes, at most every few seconds.
    """
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, disable=disable, unit=unit, file=sys.stderr,
                mininterval=0.5 if sys.stderr.isatty() else 5.0, leave=False, dynamic_ncols=True)
