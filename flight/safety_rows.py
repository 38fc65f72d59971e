"""The safety set as linear rows of the MPC's QP, linearized about a predicted trajectory.

What the paper's alpha/beta bands stand in for (ground/safety.py measures the same on the
simulator's states), as eight quantities g(x, u) >= 0 per predicted stage:

- the two quads' distance minus ``quad_separation_min_m``;
- a quad's distance from the other quad's cable (the segment payload -> that quad) minus
  ``cable_clearance_min_m`` (one row: both cables are ``cable_length`` long, so both quads
  have the same clearance, L |rho_i - s rho_j| with s = clip(rho_1 . rho_2, 0, 1));
- each cable's tension minus ``cable_tension_min_n`` (two rows). The cables are rigid in the
  paper's model, so the tension is the payload's balance: m_P (a_P + g e_z) = T1 rho1 + T2 rho2
  with a_P the payload acceleration of the continuous linear model (Ac, Bc rows of dxP, dyP,
  dzP): least squares in (T1, T2);
- cos(phi) cos(theta) of each quad minus cos(``tilt_max_deg``) (two rows: tilt <= limit);
- each quad's height above the payload minus ``payload_below_min_m`` (two rows).

Each tick, :meth:`SafetyRows.rows` linearizes g about the given trajectory (the previous
tick's plan, shifted by one tick): for stage t = 1..N the row
g(xb_t, ub_{t-1}) + Jx (x_t - xb_t) + Ju (u_{t-1} - ub_{t-1}) >= 0, written in the QP's
deviations from trim, Cx dx_t + Cu du_{t-1} >= lower. The QP makes every row soft (exact
penalty slack), so a state already outside the set keeps the QP feasible.

World frame z up, SI; the paper's state order (flight.model); cable unit vector
rho = [-sin b, -cos a cos b, sin a cos b].
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from flight.model import X_INDEX

if TYPE_CHECKING:
    from common.vehicle import VehicleParams
    from flight.config import SafetySet
    from flight.linearize import DiscreteModel

N_ROWS = 8  # quantities per stage: separation, clearance, tension x2, tilt x2, below x2
# features of g: the four cable angles, the four roll/pitch angles, the payload acceleration
_ANGLES = np.array([X_INDEX[k] for k in ("alpha1", "beta1", "alpha2", "beta2")])
_TILTS = np.array([X_INDEX[k] for k in ("phi1", "theta1", "phi2", "theta2")])
_PAYLOAD_RATES = np.array([X_INDEX[k] for k in ("x_p_dot", "y_p_dot", "z_p_dot")])
N_FEATURES = 11
FD_STEP = 1e-6  # central-difference step on the features (rad, m/s^2)


def _rho(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cable unit vectors (..., 3) for angles (...,)."""
    return np.stack([-np.sin(b), -np.cos(a) * np.cos(b), np.sin(a) * np.cos(b)], axis=-1)


class SafetyRows:
    """The eight safety quantities per stage and their linearization (see the module).

    ``dm``: the MPC's model (its trim and continuous Ac, Bc); ``vehicle``: cable length and
    payload mass; ``limits``: controller.toml ``[safety]``.
    """

    def __init__(self, dm: DiscreteModel, vehicle: VehicleParams, limits: SafetySet):
        self.n_rows = N_ROWS
        self._length = float(vehicle.cable_length)
        self._mass = float(vehicle.payload_mass)
        self._gravity = float(vehicle.gravity)
        self._x_trim = np.asarray(dm.trim.x, float)
        self._u_trim = np.asarray(dm.trim.u, float)
        n, m = np.shape(dm.Bc)
        # d(features)/dx (11, 26) and /du (11, 8): angle selections, then a_P's linear rows
        self._fx = np.zeros((N_FEATURES, n))
        self._fx[np.arange(4), _ANGLES] = 1.0
        self._fx[4 + np.arange(4), _TILTS] = 1.0
        self._fx[8:] = np.asarray(dm.Ac)[_PAYLOAD_RATES]
        self._fu = np.zeros((N_FEATURES, m))
        self._fu[8:] = np.asarray(dm.Bc)[_PAYLOAD_RATES]
        self._offset = np.array(
            [limits.quad_separation_min_m]
            + [limits.cable_clearance_min_m]
            + [limits.cable_tension_min_n] * 2
            + [math.cos(limits.tilt_max_rad)] * 2
            + [limits.payload_below_min_m] * 2
        )
        # central differences: the point itself, then +h and -h on each feature (23, 11)
        self._probe = np.vstack([np.zeros(N_FEATURES), np.eye(N_FEATURES), -np.eye(N_FEATURES)])
        self._probe *= FD_STEP

    def features(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Features (..., 11) of absolute states (..., 26) and rotor speeds (..., 8)."""
        dx, du = np.asarray(x, float) - self._x_trim, np.asarray(u, float) - self._u_trim
        f = dx @ self._fx.T + du @ self._fu.T
        f[..., :8] += self._x_trim[np.concatenate([_ANGLES, _TILTS])]
        return f

    def quantities(self, f: np.ndarray) -> np.ndarray:
        """g (..., 8) of features (..., 11); >= 0 inside the set."""
        rho1, rho2 = _rho(f[..., 0], f[..., 1]), _rho(f[..., 2], f[..., 3])
        length = self._length
        c = np.sum(rho1 * rho2, axis=-1)  # cosine of the angle between the cables
        sep = length * np.sqrt(np.maximum(2.0 - 2.0 * c, 0.0))
        # a quad from the other cable: L |rho_i - s rho_j|, s = clip(c, 0, 1), both unit
        s = np.clip(c, 0.0, 1.0)
        clear = length * np.sqrt(np.maximum(1.0 - 2.0 * s * c + s * s, 0.0))
        force = self._mass * f[..., 8:11]
        force[..., 2] += self._mass * self._gravity
        # 2x2 normal equations of [rho1 rho2] T = force
        r1, r2 = np.sum(rho1 * force, axis=-1), np.sum(rho2 * force, axis=-1)
        det = np.maximum(1.0 - c * c, 1e-9)
        t1, t2 = (r1 - c * r2) / det, (r2 - c * r1) / det
        phi1, th1, phi2, th2 = f[..., 4], f[..., 5], f[..., 6], f[..., 7]
        g = np.stack(
            [
                sep,
                clear,
                t1,
                t2,
                np.cos(phi1) * np.cos(th1),
                np.cos(phi2) * np.cos(th2),
                length * rho1[..., 2],
                length * rho2[..., 2],
            ],
            axis=-1,
        )
        return g - self._offset

    def rows(
        self, x_lin: np.ndarray, u_lin: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Rows about stages ``x_lin`` (N, 26) (stages 1..N) with inputs ``u_lin`` (N, 8)
        (the input held into each stage), absolute. Returns Cx (N, 8, 26), Cu (N, 8, 8),
        lower (N, 8): Cx[t] dx_{t+1} + Cu[t] du_t >= lower[t] in deviations from trim."""
        f = self.features(x_lin, u_lin)  # (N, 11)
        gp = self.quantities(f[:, None, :] + self._probe)  # (N, 23, 8)
        g0, k = gp[:, 0], N_FEATURES
        jac_t = (gp[:, 1 : k + 1] - gp[:, k + 1 :]).transpose(0, 2, 1) / (2 * FD_STEP)  # (N, 8, 11)
        cx, cu = jac_t @ self._fx, jac_t @ self._fu
        # g0 + J (f - f_lin) >= 0 with f - f_lin = Fx dx + Fu du - (Fx dx_lin + Fu du_lin)
        f_dev = f.copy()
        f_dev[:, :8] -= self._x_trim[np.concatenate([_ANGLES, _TILTS])]
        lower = (jac_t @ f_dev[:, :, None])[..., 0] - g0
        return cx, cu, lower

    def margins(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """g (..., 8) of absolute states (..., 26) and inputs (..., 8): the nonlinear margins."""
        return self.quantities(self.features(x, u))
