"""Control: reference trajectories (control/trajectories.py, one registered path function and parameter
dataclass per kind) and the computed-torque controller that turns the reference and the state into the
desired wrench tau_des (control/controller.py)."""

from .controller import ComputedTorque, euler_jacobian, euler_jacobian_dot, perturbed_vehicle
from .trajectories import HEADING_MODES, TRAJECTORY_KINDS, Reference, TrajectoryKind, ramped_time, trajectory

__all__ = [
    "ComputedTorque",
    "euler_jacobian",
    "euler_jacobian_dot",
    "perturbed_vehicle",
    "HEADING_MODES",
    "TRAJECTORY_KINDS",
    "Reference",
    "TrajectoryKind",
    "ramped_time",
    "trajectory",
]
