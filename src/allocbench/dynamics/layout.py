"""Layouts of the flat float64 buffers shared by the compiled dynamics kernels (dynamics.kernels) and
their Python callers (dynamics.compiled, sim.loop). Defined here once, in a module that does not import
numba: the kernels read these module constants as compile-time integers (no speed cost), the callers
pack and read the buffers with the same names.
"""

from __future__ import annotations

# Packed vehicle parameters (float64 vector of length N_PARAMS, built by compiled.vehicle_params)
MASS, WEIGHT, BUOYANCY = 0, 1, 2
R_G = 3  # (3,) centre of gravity
R_B = R_G + 3  # (3,) centre of buoyancy
I_G = R_B + 3  # (3, 3) row-major, inertia about the CG
M_A = I_G + 9  # (6, 6) row-major, added mass as given
D_LIN = M_A + 36  # (6,)
D_QUAD = D_LIN + 6  # (6,)
M_INV = D_QUAD + 6  # (6, 6) (M_RB + M_A)^-1, exactly plant.mass_matrix_inverse
M_RB_SYM = M_INV + 36  # (6, 6) 0.5 (M_RB + M_RB^T), as hydro.coriolis uses it
M_A_SYM = M_RB_SYM + 36  # (6, 6) 0.5 (M_A + M_A^T) = M_A bit for bit (Vehicle: M_A exactly symmetric)
N_PARAMS = M_A_SYM + 36  # 174

# DH table columns
KIND, THETA_OFFSET, D_OFFSET, LINK_A, COS_ALPHA, SIN_ALPHA, COORD = 0, 1, 2, 3, 4, 5, 6
N_TABLE_COLS = 7
PRISMATIC, REVOLUTE = 0.0, 1.0

# Closed-loop recorder rows (steps, LOOP_COLS + 2n), one per control step:
#   t | eta_ref (6) | eta (6) | nu (6) | tau_des (6) | tau_alloc (6) | tau_act (6) | f_cmd (n) | f_act (n)
LOOP_T = 0
LOOP_EREF = LOOP_T + 1
LOOP_ETA = LOOP_EREF + 6
LOOP_NU = LOOP_ETA + 6
LOOP_TDES = LOOP_NU + 6
LOOP_TALLOC = LOOP_TDES + 6
LOOP_TACT = LOOP_TALLOC + 6
LOOP_COLS = LOOP_TACT + 6  # f_cmd starts here, f_act n columns later

# Fault kinds in the loop's fault table, and the loop kernels' verdicts
FAULT_OFF, FAULT_EFFICIENCY, FAULT_STUCK = 0.0, 1.0, 2.0
LOOP_FINE, LOOP_NOT_FINITE, LOOP_POSITION, LOOP_PITCH = 0, 1, 2, 3

# T200 supply stage (dynamics.supply_kernels, sim.supply): rows of the packed buffers
UNIT_T200, UNIT_LO, UNIT_HI, UNIT_RATE = 0, 1, 2, 3  # units (4, n)
WORK_COL, WORK_PWM, WORK_THRUST, WORK_MIDS = 0, 1, 2, 3  # work (4, 801)
STATE_VOC, STATE_R, STATE_RES, STATE_M, STATE_V, STATE_LOW, STATE_HIGH, STATE_OUT = range(8)  # state (12 + 2 m,)
# the battery's charge (sim.supply): SoC, full charge in A s (0: none modelled), dt, and the m breakpoints of
# V_oc(SoC) (model.battery) from STATE_OCV on: m SoC values, then m voltages
STATE_SOC, STATE_CAP, STATE_DT, STATE_NOCV, STATE_OCV = 8, 9, 10, 11, 12
SUPPLY_BROWN_OUT, SUPPLY_EMPTY = 1, 2  # supply_step's verdicts (0: supplied)
REC_LO, REC_HI, REC_PWM, REC_I, REC_F = range(5)  # rec (steps, 5, n)
