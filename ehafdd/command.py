"""The position command a study, a campaign and the observability report drive the truth with:
``offset + amplitude * sin(omega t)``, defined once for the model side and the runtime.

A scenario file names its fields (``[command] offset_deg, amplitude_deg, omega_rad_s``), the
runtime's truth takes them as ``(offset, amplitude, omega_rad_s)`` and the model side's
observability report simulates the same command; this module imports neither side (nor numpy).
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class Command:
    """A position command ``offset + amplitude * sin(omega t)`` in the truth model's command unit.

    The fields carry a scenario file's names (``offset_deg``, ``amplitude_deg``, ``omega_rad_s``;
    degrees for the shipped models); :attr:`offset`, :attr:`amplitude` and :attr:`omega` are the
    same values under the model side's names.  The paper's command is ``0.5 + 0.5 sin(18 t)`` deg
    (:data:`PAPER_COMMAND`).

    Examples
    --------
    >>> c = Command(0.5, 1.0, 25.0)
    >>> c.as_tuple(), (c.offset, c.amplitude, c.omega), round(c.period(), 4)
    ((0.5, 1.0, 25.0), (0.5, 1.0, 25.0), 0.2513)
    >>> c.as_dict()
    {'offset_deg': 0.5, 'amplitude_deg': 1.0, 'omega_rad_s': 25.0}
    >>> c.as_report_dict()
    {'offset': 0.5, 'amplitude': 1.0, 'omega_rad_s': 25.0}
    """

    offset_deg: float
    amplitude_deg: float
    omega_rad_s: float

    @property
    def offset(self) -> float:
        """The offset in the truth's command unit (:attr:`offset_deg`)."""
        return self.offset_deg

    @property
    def amplitude(self) -> float:
        """The amplitude of the sine in the truth's command unit (:attr:`amplitude_deg`)."""
        return self.amplitude_deg

    @property
    def omega(self) -> float:
        """The angular frequency of the sine, rad/s (:attr:`omega_rad_s`)."""
        return self.omega_rad_s

    def period(self) -> float | None:
        """One period of the sine in s, or None when it does not oscillate."""
        return 2 * math.pi / self.omega if self.omega > 0 and self.amplitude != 0 else None

    def as_dict(self) -> dict:
        """The command as ``{offset_deg, amplitude_deg, omega_rad_s}`` (the scenario file's
        keys)."""
        return {"offset_deg": self.offset_deg, "amplitude_deg": self.amplitude_deg,
                "omega_rad_s": self.omega_rad_s}

    def as_report_dict(self) -> dict:
        """The command as ``{offset, amplitude, omega_rad_s}``, as the observability report
        writes it (beside the truth's command unit)."""
        return {"offset": self.offset, "amplitude": self.amplitude, "omega_rad_s": self.omega}

    def as_tuple(self) -> tuple[float, float, float]:
        """The command as ``(offset_deg, amplitude_deg, omega_rad_s)``, the truth's argument
        order."""
        return (self.offset_deg, self.amplitude_deg, self.omega_rad_s)


#: The paper's command: ``0.5 + 0.5 sin(18 t)`` deg.
PAPER_COMMAND = Command(0.5, 0.5, 18.0)
