"""What a forcing command may be: the bounds a parameter set puts on it, and the error an
unusable input raises."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

__all__ = ['InputError', 'ForcingLimits', 'is_cell']


def is_cell(values: Mapping[str, Any]) -> bool:
    """True if the parameters describe a fluid cell (a non-empty ``robots`` list)."""
    return bool(values.get('robots'))


class InputError(ValueError):
    """An input (a command, a message) that cannot be used; the message says why."""


@dataclass(frozen=True)
class ForcingLimits:
    """Bounds on a forcing command: ``|a|, |b| <= max_amplitude_m_s2``, ``0 <= third <=
    max_third`` (``third_name`` and ``third_units`` name it in messages)."""

    max_amplitude_m_s2: float
    max_third: float
    third_name: str = 'stiffness'
    third_units: str = 'N/m'

    @classmethod
    def from_values(cls, values: Mapping[str, Any]) -> 'ForcingLimits':
        """The limits a parameter set configures (``max_amplitude_m_s2`` and, by
        ``robot_type``, ``max_stiffness_n_m`` or ``max_rod_amplitude_m``)."""
        if values.get('robot_type', 'spring') == 'rod' and not is_cell(values):
            return cls(values['max_amplitude_m_s2'], values['max_rod_amplitude_m'],
                       'rod amplitude', 'm')
        return cls(values['max_amplitude_m_s2'], values['max_stiffness_n_m'])

    def check(self, a: float, b: float, third: float) -> None:
        """Raise :class:`InputError` naming the first value outside the limits."""
        for name, v in (('a', a), ('b', b)):
            if abs(v) > self.max_amplitude_m_s2:
                raise InputError(f'forcing {name} = {v:g} m/s^2 exceeds max_amplitude_m_s2 = '
                                 f'{self.max_amplitude_m_s2:g} m/s^2')
        if third < 0:
            raise InputError(f'{self.third_name} = {third:g} {self.third_units} is negative')
        if third > self.max_third:
            raise InputError(f'{self.third_name} = {third:g} {self.third_units} exceeds the '
                             f'maximum {self.max_third:g} {self.third_units}')
