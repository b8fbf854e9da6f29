"""The battery's open-circuit voltage as a function of its state of charge (a 4S Li-ion pack).

V_oc(SoC) = CELLS * ocv_cell(SoC), ocv_cell linear between the breakpoints of the package's
data/battery/liion-21700-ocv.csv (source in its README: the Samsung INR21700-40T table of Sunil,
Pattipati and Balasingam, IEEE TIM 2025), SoC in [0, 1]: 10.0 V empty, 16.8 V full. A scenario's
[battery] with capacity_Ah starts at the state of charge whose V_oc is battery.voltage (the inverse,
soc_at) and draws charge from it every control step (sim.supply).
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from functools import lru_cache
from importlib.resources import files

import numpy as np

CELLS = 4  # in series: the BlueROV2's 14.8 V pack


@dataclass(frozen=True)
class OcvCurve:
    """Breakpoints of the pack's V_oc(SoC): soc increasing from 0 to 1, volts increasing."""

    soc: np.ndarray
    volts: np.ndarray

    def voltage(self, soc: float | np.ndarray) -> np.ndarray:
        """V_oc at `soc` (clipped into [0, 1]), linear between the breakpoints."""
        return np.interp(np.clip(soc, 0.0, 1.0), self.soc, self.volts)

    def soc_at(self, volts: float) -> float:
        """The state of charge whose V_oc is `volts` (in [empty, full])."""
        if not self.empty <= volts <= self.full:
            raise ValueError(f"{volts:g} V is outside the pack's [{self.empty:g}, {self.full:g}] V")
        return float(np.interp(volts, self.volts, self.soc))

    @property
    def empty(self) -> float:
        return float(self.volts[0])

    @property
    def full(self) -> float:
        return float(self.volts[-1])


@lru_cache(maxsize=1)
def ocv_curve() -> OcvCurve:
    """The 4S pack's curve from the package data, read once."""
    text = (files("allocbench") / "data" / "battery" / "liion-21700-ocv.csv").read_text()
    data = np.loadtxt(io.StringIO(text), delimiter=",", skiprows=1)
    soc, volts = data[:, 0], CELLS * data[:, 1]
    if soc[0] != 0.0 or soc[-1] != 1.0 or (np.diff(soc) <= 0).any() or (np.diff(volts) <= 0).any():
        raise ValueError("battery data: soc must rise from 0 to 1 and the voltage with it")
    for a in (soc, volts):
        a.flags.writeable = False
    return OcvCurve(soc, volts)
