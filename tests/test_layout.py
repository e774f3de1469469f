"""The package's layout: floors that import only downward, and no import cycles.

Floors, lowest first (a module may import its own package, or a lower floor, nothing else):

0. ``bd_ros`` itself, :mod:`bd_ros.extras`, :mod:`bd_ros.common` (helpers every floor shares)
1. :mod:`bd_ros.core.model`: the physics
2. :mod:`bd_ros.core.world` and :mod:`bd_ros.core.control`, which never import each other
3. :mod:`bd_ros.core.loops` and the :mod:`bd_ros.core` package (which re-exports)
4. :mod:`bd_ros.config` (parameters) and :mod:`bd_ros.logio` (MCAP logs)
5. :mod:`bd_ros.conversions`, :mod:`bd_ros.forcing_replay`, :mod:`bd_ros.view`, :mod:`bd_ros.sweep`
6. :mod:`bd_ros.cli`, :mod:`bd_ros.nodes`, :mod:`bd_ros.gym`: the entry points
7. :mod:`bd_ros.demo`, which runs the nodes and the tools

Imports inside functions count as well as those at the top of a module.
"""
from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / 'bd_ros'

FLOORS = (
    ('bd_ros', 'bd_ros.extras', 'bd_ros.common'),
    ('bd_ros.core.model',),
    ('bd_ros.core.world', 'bd_ros.core.control'),
    ('bd_ros.core.loops', 'bd_ros.core'),
    ('bd_ros.config', 'bd_ros.logio'),
    ('bd_ros.conversions', 'bd_ros.forcing_replay', 'bd_ros.view', 'bd_ros.sweep'),
    ('bd_ros.cli', 'bd_ros.nodes', 'bd_ros.gym'),
    ('bd_ros.demo',),
)


def modules() -> dict[str, Path]:
    out = {}
    for f in PACKAGE.rglob('*.py'):
        parts = list(f.relative_to(PACKAGE.parent).with_suffix('').parts)
        if parts[-1] == '__init__':
            parts.pop()
        out['.'.join(parts)] = f
    return out


def imports(name: str, path: Path, known: set[str]) -> set[str]:
    """The package's modules that ``name`` imports anywhere in its source."""
    package = name.split('.') if path.name == '__init__.py' else name.split('.')[:-1]
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ''
            if node.level:
                base = '.'.join(package[:len(package) - node.level + 1] + ([base] if base else []))
            targets = [base] + [f'{base}.{a.name}' for a in node.names]
        else:
            continue
        out.update(t for t in targets if t in known and t != name)
    return out


def unit(name: str) -> tuple[int, str]:
    """``(floor, unit)`` of a module: the longest prefix listed in :data:`FLOORS`."""
    best = None
    for floor, units in enumerate(FLOORS):
        for u in units:
            inside = name == u or (u != 'bd_ros' and name.startswith(u + '.'))
            if inside and (best is None or len(u) > len(best[1])):
                best = (floor, u)
    assert best is not None, f'{name} is on no floor: add it to FLOORS'
    return best


def graph() -> dict[str, set[str]]:
    mods = modules()
    return {m: imports(m, p, set(mods)) for m, p in mods.items()}


def test_every_module_is_on_a_floor():
    for m in modules():
        unit(m)


def test_imports_point_down_or_stay_in_their_own_unit():
    wrong = []
    for m, targets in graph().items():
        floor, own = unit(m)
        for t in sorted(targets):
            t_floor, t_unit = unit(t)
            if t_unit == own or t == 'bd_ros':    # the package root holds only its version
                continue
            if t_floor >= floor:
                wrong.append(f'{m} (floor {floor}) imports {t} (floor {t_floor})')
    assert not wrong, 'imports that point up or sideways:\n' + '\n'.join(wrong)


def test_no_import_cycles():
    edges = graph()
    cycles, state, stack = [], {}, []

    def visit(v):
        state[v] = 'open'
        stack.append(v)
        for w in sorted(edges[v]):
            if state.get(w) == 'open':
                cycles.append(stack[stack.index(w):] + [w])
            elif w not in state:
                visit(w)
        stack.pop()
        state[v] = 'done'

    for v in sorted(edges):
        if v not in state:
            visit(v)
    assert not cycles, 'import cycles:\n' + '\n'.join(' -> '.join(c) for c in cycles)


def test_the_checker_sees_an_upward_import(tmp_path):
    """The graph is read from the source: a module of the model importing the world is caught."""
    f = tmp_path / 'probe.py'
    f.write_text('def f():\n    from bd_ros.core.world import cell\n')
    found = imports('bd_ros.core.model.probe', f, set(modules()))
    assert 'bd_ros.core.world.cell' in found
    assert unit('bd_ros.core.world.cell')[0] > unit('bd_ros.core.model.probe')[0]
