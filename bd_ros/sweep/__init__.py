"""Parameter sweeps of the BD-robot: steering maps and validity maps (``bd-sweep``).

:mod:`.spec` reads and checks a sweep specification and expands it into points;
:mod:`.evaluate` turns points into the core's terms and computes a batch of them;
:mod:`.store` keeps finished batches on disk (resumable) and merges them; :mod:`.runner` runs
the batches serially, on a local process pool or on a Dask cluster; :mod:`.plots` draws the
maps; :mod:`.run` ties them together (:func:`~bd_ros.sweep.run.run_sweep`, what ``bd-sweep``
does). The vectorized averaged model itself is the core's :mod:`bd_ros.core.model.maps`.
"""
from .spec import SpecError, SweepSpec, load_spec, parse_spec

__all__ = ['SpecError', 'SweepSpec', 'load_spec', 'parse_spec']
