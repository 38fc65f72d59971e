"""Index layout of the plant's flat state vector and parameter vector (shared by the kernels).

State x (NX = 40), world frame z up, SI: positions of quad 1, quad 2, payload (3 each);
their velocities (3 each); unit quaternions wxyz body->world of quad 1, quad 2 (4 each);
body rates of quad 1, quad 2 (3 each, body frame, rad/s); the 8 actual rotor speeds
(rad/s, quad 1 rotors 1-4 then quad 2 rotors 1-4).
"""

POS = (0, 3, 6)  # quad 1, quad 2, payload
VEL = (9, 12, 15)
QUAT = (18, 22)
RATE = (26, 29)
ROTOR = 32
NX = 40

# Parameter vector p (NP): the plant's constants (sim.plant.PlantParameters: per-quad
# masses, one inertia for both quads), motor lag and Baumgarte gains.
M_QUAD = (0, 1)  # quad 1, quad 2
M_PAYLOAD, I_XX, I_YY, I_ZZ, GRAVITY, ARM, CABLE, K_F, K_M = range(2, 11)
MOTOR_TAU, DRIFT_VEL_GAIN, DRIFT_POS_GAIN = 11, 12, 13
NP = 14

# External force vector (NE): world-frame forces on quad 1, quad 2, payload (wind, gusts).
NE = 9
