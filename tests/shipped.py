"""The shipped configuration (``config/bd_ros.yaml``) as the tests use it.

The shipped dynamics node runs at room temperature. Tests of deterministic behaviour (agreement
with closed forms and with the core run independently, exact re-simulation at every stamp) use
:data:`NOISE_FREE_CONFIG`: the same file, with ``temperature_k: 0`` wherever it sets a
temperature (the shipped robot, forcing and rates, without thermal noise).
"""
from __future__ import annotations

import atexit
import shutil
import tempfile
from pathlib import Path

import yaml

CONFIG = Path(__file__).resolve().parent.parent / 'config' / 'bd_ros.yaml'


def _noise_free() -> Path:
    doc = yaml.safe_load(CONFIG.read_text())
    changed = 0
    for section in doc.values():
        params = section.get('ros__parameters', {})
        if 'temperature_k' in params:
            params['temperature_k'] = 0.0
            changed += 1
    assert changed, f'{CONFIG} sets no temperature_k: use it as it is'
    tmp = Path(tempfile.mkdtemp(prefix='bd_ros_noise_free_'))
    atexit.register(shutil.rmtree, tmp, True)
    out = tmp / 'bd_ros.yaml'
    out.write_text(yaml.safe_dump(doc, sort_keys=False))
    return out


NOISE_FREE_CONFIG = _noise_free()
