"""Vehicle dynamics.

dh       -- the paper's DH-based Newton-Euler inverse dynamics (controller model)
hydro    -- Fossen's body-frame 6-DOF model (independent reference)
plant    -- quaternion state, forward dynamics and RK4 integration (simulation plant)
compiled -- fast paths (numba kernels in `kernels`, imported on first use); warm_up() compiles/loads them
"""

from .compiled import warm_up

__all__ = ["warm_up"]
