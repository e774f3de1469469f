"""``bd-sim``'s text output: the summaries of a run, a comparison of the models and a replay.

Each function turns the JSON-ready documents of :mod:`bd_ros.cli.sim` (what ``--json`` prints)
into the lines a reader sees, in the case's units: um and um/s in SI mode, L and L*omega in the
paper's units.
"""
from __future__ import annotations

import math
from typing import Any

from bd_ros.cli.sim_case import PROG, Case
from bd_ros.core.world.simulator import MODELS

__all__ = ['MODEL_TEXT', 'text_single', 'text_compare', 'text_replay']

_NS = 1_000_000_000


def _deg(a: float) -> str:
    return f'{math.degrees(a):8.2f} deg'


class _Fmt:
    """Number formatting in the case's units: um and um/s in SI mode, L and L*omega otherwise."""

    def __init__(self, case: Case):
        self.si = case.mode == 'si'

    def length(self, v: float) -> str:
        return f'{v * 1e6:.4g} um' if self.si else f'{v:.4g} L'

    def speed(self, v: float) -> str:
        return f'{v * 1e6:.4g} um/s' if self.si else f'{v:.4g} L*omega'

    def velocity(self, v) -> str:
        if self.si:
            return f'({v[0] * 1e6:.4g}, {v[1] * 1e6:.4g}) um/s'
        return f'({v[0]:.4g}, {v[1]:.4g}) L*omega'

    def time(self, v: float | None) -> str:
        if v is None or not math.isfinite(v):
            return 'inf'
        return f'{v:.4g} s' if self.si else f'{v:.4g} /omega'

    def rate(self, v: float) -> str:
        return f'{v:.4g} rad/s' if self.si else f'{v:.4g} omega'


_REGIME_TEXT = {
    'straight': 'straight motion: the heading settles on a stable rectilinear state',
    'rotating': 'rotation: no stable rectilinear state, the robot keeps turning',
    'still': 'still: zero forcing, no mean motion',
}
MODEL_TEXT = {'averaged': 'averaged model (corrected, physics.md sec. 3)',
               'printed': "printed model (the paper's eq. X-phi-final as printed)",
               'full': 'full model (every forcing period resolved)'}


def _describe_text(case: Case, desc: dict[str, Any], title: str) -> list[str]:
    fm, p = _Fmt(case), case.p
    lines = [title]
    g = desc['robot']['groups']
    if case.robot is not None:
        r = case.robot
        third = (f'stiffness {r.stiffness_n_m:.4g} N/m' if r.robot_type == 'spring'
                 else f'rod amplitude {fm.length(r.rod_amplitude_m)}')
        lines.append(f'robot     {r.robot_type}: R1 = {fm.length(r.radius1_m)}, '
                     f'R2 = {fm.length(r.radius2_m)}, L = {r.rest_length_m * 1e3:.4g} mm, '
                     f'eta = {r.viscosity_pa_s:.4g} Pa s, omega = {r.omega_rad_s:.4g} rad/s '
                     f'({r.omega_rad_s / (2 * math.pi):.4g} Hz), M = {r.excess_mass_kg:.4g} kg, '
                     f'{third}')
        lines.append(f'          paper\'s groups: R1* = {g["R1"]:.4g}, R2* = {g["R2"]:.4g}, '
                     f'delta = {g["delta"]:.4g}, m = eps*alpha = {g["m"]:.4g}'
                     + (f', k* = {g["k"]:.4g}' if p.robot_type == 'spring'
                        else f', eps = {g["eps"]:.4g}'))
    else:
        lines.append(f'robot     {p.robot_type} (dimensionless): R1 = {g["R1"]:.4g}, '
                     f'R2 = {g["R2"]:.4g}, delta = {g["delta"]:.4g}, eps = {g["eps"]:.4g}, '
                     f'alpha = {g["alpha"]:.4g}'
                     + (f', k* = {g["k"]:.4g}' if p.robot_type == 'spring' else ''))
    acc = 'm/s^2' if case.mode == 'si' else '(dimensionless)'
    if case.elliptic is not None:
        lines.append(f'forcing   g = (-a sin wt, b cos wt), a = {case.elliptic[0]:.4g}, '
                     f'b = {case.elliptic[1]:.4g} {acc}')
    else:
        h = desc['forcing']['harmonics']
        lines.append(f'forcing   {len(h)} harmonic(s) of orders '
                     f'{", ".join(str(e["order"]) for e in h)}, |g| <= '
                     f'{case.forcing.g_max:.4g} {acc}')
    x0, y0, phi0 = desc['initial'].values()
    lines.append(f'run       {fm.time(case.end_time)} ({case.periods:.6g} forcing periods) '
                 f'from x = {fm.length(x0)}, y = {fm.length(y0)}, heading {_deg(phi0).strip()}')
    return lines


def _states_text(case: Case, s: dict[str, Any]) -> list[str]:
    fm = _Fmt(case)
    lines = [f'regime    {_REGIME_TEXT[s["regime"]]} ({s["prediction_model"]} prediction)']
    if s['rectilinear_states']:
        lines.append(f'states    {"heading":>12} {"course":>12} {"speed":>16} {"stable":>7}'
                     f'  time constant')
        for st in s['rectilinear_states']:
            lines.append(f'          {_deg(st["heading"]):>12} {_deg(st["course"]):>12} '
                         f'{fm.speed(st["speed"]):>16} {"yes" if st["stable"] else "no":>7}'
                         f'  {fm.time(st["time_constant"])}')
    elif s['regime'] == 'still' and case.elliptic == (0.0, 0.0):
        lines.append('          (no forcing: give --a and --b, or a --config that sets '
                     'forcing_a_m_s2 / forcing_b_m_s2)')
    return lines


def _result_text(case: Case, s: dict[str, Any]) -> list[str]:
    fm = _Fmt(case)
    f = s['final']
    mean = ''
    if s['model'] == 'full' and f['mean_heading'] is not None:
        mean = f' (mean over the last period {_deg(f["mean_heading"]).strip()})'
    return [f'result    x = {fm.length(f["x"])}, y = {fm.length(f["y"])}, '
            f'heading {_deg(f["heading"]).strip()}{mean} after {fm.time(s["end_time"])}',
            f'          mean velocity {fm.velocity(s["mean_velocity"])}, speed '
            f'{fm.speed(s["mean_speed"])}, course '
            f'{_deg(math.atan2(s["mean_velocity"][1], s["mean_velocity"][0])).strip()}; '
            f'mean rotation rate {fm.rate(s["mean_rotation_rate"])}']


def text_single(case: Case, desc: dict[str, Any], s: dict[str, Any]) -> str:
    title = f'{PROG}: {MODEL_TEXT[s["model"]]}, ' + (
        f'SI units{f" ({case.config})" if case.config else " (parameter defaults)"}'
        if case.mode == 'si' else "the paper's units (length L, time 1/omega)")
    lines = _describe_text(case, desc, title) + _states_text(case, s) + _result_text(case, s)
    return '\n'.join(lines)


def text_compare(case: Case, desc: dict[str, Any], runs: dict[str, dict[str, Any]],
                 diff: dict[str, dict[str, Any]]) -> str:
    fm = _Fmt(case)
    title = f'{PROG}: averaged, printed and full models on the same case ' + (
        '(SI units)' if case.mode == 'si' else "(the paper's units)")
    lines = _describe_text(case, desc, title)
    for name in MODELS:
        s = runs[name]
        lines.append('')
        lines.append(f'[{name}] {MODEL_TEXT[name]}')
        if name != 'full':
            lines += _states_text(case, s)
        lines += _result_text(case, s)
    lines.append('')
    lines.append('differences from the full model:')
    lines.append('  model      final heading   mean velocity (relative)       '
                 'mean rotation rate (relative)')
    for name, d in diff.items():
        rel_v = ('-' if d['mean_velocity_relative'] is None
                 else f'{100 * d["mean_velocity_relative"]:.3g}%')
        rel_w = ('-' if d['mean_rotation_rate_relative'] is None
                 else f'{100 * d["mean_rotation_rate_relative"]:.3g}%')
        lines.append(f'  {name:<9}{_deg(d["final_heading_difference"])}   '
                     f'{fm.speed(d["mean_velocity_difference"]):>14} ({rel_v:>7})   '
                     f'{fm.rate(d["mean_rotation_rate_difference"]):>16} ({rel_w:>7})')
    return '\n'.join(lines)


def text_replay(doc: dict[str, Any]) -> str:
    """The summary of a forcing replay (:func:`bd_ros.forcing_replay.replay`'s document)."""
    t0 = doc['start_time_ns']
    span = (doc['end_time_ns'] - t0) / _NS
    lines = [f'{PROG}: forcing replay of {doc["log"]} ({MODEL_TEXT[doc["model"]]}, '
             f'{doc["robot_type"]} robot, configuration {doc["config_source"] or "logged"})',
             f'run       {doc["poses"]} poses over {span:.6g} s of node clock from t0 = '
             f'{t0 // _NS}.{t0 % _NS:09d} s',
             f'forcings  {len(doc["applications"])} applied (the one in force at t0 first), '
             f'each at the node-clock time the node applied it']
    for a in doc['applications']:
        f = ', '.join(f'{v:.6g}' for v in a['forcing'])
        dt = (a['applied_at_ns'] - t0) / _NS
        lines.append(f'          [{f}] from t0 {"-" if dt < 0 else "+"} {abs(dt):.9f} s')
    lines.append(f'largest difference from the logged poses: position '
                 f'{doc["max_position_difference"]:.3g} m (at t0 + '
                 f'{doc["max_position_difference_at"] - doc["start_time"]:.6g} s), heading '
                 f'{doc["max_heading_difference"]:.3g} rad (at t0 + '
                 f'{doc["max_heading_difference_at"] - doc["start_time"]:.6g} s)')
    return '\n'.join(lines)
