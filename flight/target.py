"""Steady-state target of the offset-free MPC: the trim that cancels an estimated disturbance.

For a constant generalized-acceleration disturbance d (13,) (flight.observer), find the
state and input deviations from the model's trim at which the linear model is at rest:

    Ac xs + Bc us + E d = 0,   xs = [0 on positions and all rates; angles a (10,)],

i.e. the 13 rate rows  Ac[rates, angles] a + Bc[rates] us = -d  in the 18 unknowns
(cable and Euler angles, rotor speeds). Of its solutions we take the one of least
a' Wa a + us' R us (Wa, R: the MPC's own weights on those entries), in closed form. A
rest point of the continuous model is one of its ZOH discretization too, so with the
MPC's prediction model x+ = A x + B u + B_d d it is a fixed point. The payload position
is free (the model is translation invariant): the reference sets it.

With a ``band`` (the QP's alpha/beta bands shrunk by a margin), a least-norm target whose
cable angles leave the band is replaced by the least-cost one inside it (the rest point is
not unique: 18 unknowns, 13 rows), and where no rest point inside exists (a lateral force on
the payload needs the cables tilted by about F / (m_P g)) by the one of least band excess,
``excess`` (26,): the MPC then moves its bands by it (flight.offset_free). Without it the
MPC keeps the angle in its band and cannot hold the rest point: measured in process, a
constant 0.15 N y-wind on the payload left a 2.2 m offset and 0.2 N ran to the geofence;
quad mass x1.1 (least-norm beta target outside the band) hovered in a 7 mm limit cycle.
Solved exactly: every choice of the four band entries free / at lower / at upper bound is
an equality-constrained least-norm problem whose map is precomputed; the cheapest
feasible one is the optimum (convex).
"""

from __future__ import annotations

import itertools

import numpy as np

from flight.linearize import DiscreteModel

#: paper-state indices of the 10 angles (alpha, beta, phi, theta, psi of both quads)
ANGLES = np.array([6, 8, 10, 12, 14, 16, 18, 20, 22, 24])
#: paper-state indices of the 13 rates (the rows a disturbance acts on)
RATES = np.arange(1, 26, 2)


class SteadyStateTarget:
    """``solve(d) -> (dx_target (26,), du_target (8,))`` deviations from the model's trim.

    ``q_diag`` (26,), ``r_diag`` (8,): the MPC's weights (only the angle entries of Q and R
    are used); a zero angle weight is floored at ``min_weight``.
    """

    def __init__(
        self, dm: DiscreteModel, q_diag, r_diag, min_weight: float = 1e-6,
        band: TargetBand | None = None,
    ):  # fmt: skip
        m = np.hstack([dm.Ac[np.ix_(RATES, ANGLES)], dm.Bc[RATES]])  # (13, 18)
        w = np.concatenate([np.asarray(q_diag, float)[ANGLES], np.asarray(r_diag, float)])
        w_inv = 1.0 / np.maximum(w, min_weight)
        gram = (m * w_inv) @ m.T
        if np.linalg.matrix_rank(gram) < m.shape[0]:
            raise ValueError("the steady-state target is not solvable for every disturbance")
        # least-norm map: z = -W^-1 M' (M W^-1 M')^-1 d
        self._map = -(w_inv[:, None] * m.T) @ np.linalg.inv(gram)  # (18, 13)
        self._n = dm.A.shape[0]
        self.band = band
        self.excess = np.zeros(self._n)  # band excess of the last target (26,)
        if band is not None:
            self._sets = _active_set_maps(m, np.maximum(w, min_weight), band)
            self._sets_weights = np.concatenate(
                [np.maximum(w, min_weight), np.full(band.where.size, band.excess_weight)]
            )

    @property
    def rest_map(self) -> np.ndarray:
        """(18, 13): d -> the least-norm rest point [angles (10, ANGLES order), rotor speeds
        (8)], without the band (the inner loop's force feedforward)."""
        return self._map

    def solve(self, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Target deviations for disturbance ``d`` (13,): (dx (26,), du (8,)); with a band
        also ``excess`` (26,), the part of the target's cable angles the band cannot hold."""
        d = np.asarray(d, float)
        z = self._map @ d
        self.excess = np.zeros(self._n)
        if self.band is not None:
            zb = z[self.band.where]
            if np.any(zb < self.band.lower) or np.any(zb > self.band.upper):
                z = self._bounded(d)
        dx = np.zeros(self._n)
        dx[ANGLES] = z[: ANGLES.size]
        return dx, z[ANGLES.size :]

    def _bounded(self, d: np.ndarray) -> np.ndarray:
        maps, offsets, free = self._sets
        y = maps @ d + offsets  # (sets, 18 + k): z and the band excess e
        band = self.band
        c = y[:, band.where] - y[:, 18:]  # the in-band part of each set's band entries
        tol = 1e-9
        ok = np.all(~free | ((c >= band.lower - tol) & (c <= band.upper + tol)), axis=1)
        cost = np.einsum("ij,j,ij->i", y, self._sets_weights, y)
        best = int(np.argmin(np.where(ok, cost, np.inf)))
        z, e = y[best, :18], y[best, 18:]
        self.excess[ANGLES[band.where]] = e
        return z


class TargetBand:
    """Bounds on the target's cable angles: ``where`` indices into the 18 target unknowns
    (the 10 angles, then the 8 rotor speeds), ``lower``/``upper`` deviations from trim (rad),
    ``excess_weight``: the cost of a rad^2 of unavoidable excess (the MPC's angle weights
    are 1 per rad^2: a large value keeps the excess to what no rest point inside avoids)."""

    def __init__(self, where, lower, upper, excess_weight: float = 1e4):
        self.where = np.asarray(where)
        self.lower = np.asarray(lower, float)
        self.upper = np.asarray(upper, float)
        if np.any(self.lower > self.upper):
            raise ValueError("target band: lower above upper")
        self.excess_weight = float(excess_weight)


def _active_set_maps(m: np.ndarray, w: np.ndarray, band: TargetBand):
    """For every assignment of the k band entries to free / lower / upper: the affine map
    d -> y = [z (18), e (k)] minimising z' W z + rho e' e subject to M z = -d and, for the
    bound entries, z_b - e = bound (always solvable: e absorbs what M z = -d cannot leave
    inside). Returns maps (S, 18 + k, 13), offsets (S, 18 + k), free (S, k) bool."""
    k, n = band.where.size, m.shape[1]
    h_inv = 1.0 / np.concatenate([w, np.full(k, band.excess_weight)])
    maps, offsets, frees = [], [], []
    for choice in itertools.product((0, -1, 1), repeat=k):
        rows, rhs_b = [np.hstack([m, np.zeros((m.shape[0], k))])], []
        for i, c in enumerate(choice):
            if c:
                r = np.zeros(n + k)
                r[band.where[i]], r[n + i] = 1.0, -1.0
                rows.append(r[None])
                rhs_b.append(band.lower[i] if c < 0 else band.upper[i])
        C = np.vstack(rows)
        g = (h_inv[:, None] * C.T) @ np.linalg.inv((C * h_inv) @ C.T)  # (n + k, rows)
        maps.append(-g[:, : m.shape[0]])
        offsets.append(g[:, m.shape[0] :] @ np.asarray(rhs_b) if rhs_b else np.zeros(n + k))
        frees.append([c == 0 for c in choice])
    return np.array(maps), np.array(offsets), np.array(frees)
