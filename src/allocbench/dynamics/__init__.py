"""Vehicle dynamics.

dh     -- the paper's DH-based Newton-Euler inverse dynamics (controller model)
hydro  -- Fossen's body-frame 6-DOF model (independent reference)
plant  -- quaternion state, forward dynamics and RK4 integration (simulation plant)
"""
