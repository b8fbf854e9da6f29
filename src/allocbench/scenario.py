"""Scenario files (TOML, schema 1): validation and loading into frozen dataclasses.

Every problem found in a file is collected and raised at once as a ScenarioError whose
message lists one problem per line, each prefixed with its key path.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def frozen_array(a, shape=None) -> np.ndarray:
    arr = np.array(a, dtype=float)
    if shape is not None:
        arr = arr.reshape(shape)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class Vehicle:
    """Rigid body and hydrodynamics, body axes FRD about the origin CO.

    inertia: (3, 3) about the CG; added_mass: (6, 6) symmetric PSD (M_A);
    damping D(nu_r) nu_r = (linear + quadratic * |nu_r|) * nu_r, elementwise (positive magnitudes);
    buoyancy B in N; weight W = mass * gravity.
    """

    name: str
    mass: float
    inertia: np.ndarray
    center_of_gravity: np.ndarray
    center_of_buoyancy: np.ndarray
    buoyancy: float
    added_mass: np.ndarray
    linear_damping: np.ndarray
    quadratic_damping: np.ndarray
    gravity: float = 9.81

    def __post_init__(self) -> None:
        object.__setattr__(self, "inertia", frozen_array(self.inertia, (3, 3)))
        object.__setattr__(self, "center_of_gravity", frozen_array(self.center_of_gravity, (3,)))
        object.__setattr__(self, "center_of_buoyancy", frozen_array(self.center_of_buoyancy, (3,)))
        object.__setattr__(self, "added_mass", frozen_array(self.added_mass, (6, 6)))
        object.__setattr__(self, "linear_damping", frozen_array(self.linear_damping, (6,)))
        object.__setattr__(self, "quadratic_damping", frozen_array(self.quadratic_damping, (6,)))

    @property
    def weight(self) -> float:
        return self.mass * self.gravity
