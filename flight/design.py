"""Design figures of the flight controller: trim, controllability, spectral radii, QP size."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from common.timing import load_timing
from common.vehicle import load_vehicle
from flight.config import load_controller_config
from flight.linearize import discrete_model
from flight.lqr import LqrController
from flight.model import Q_INDEX
from flight.mpc import MpcController

#: relative tolerance of the SVD rank decisions in :func:`controllability_rank`
CTRB_RTOL = 1e-9


def controllability_rank(A: np.ndarray, B: np.ndarray, rtol: float = CTRB_RTOL) -> int:
    """Dimension of the reachable subspace of (A (n,n), B (n,m)), robust to bad scaling.

    The raw matrix [B, AB, ..., A^(n-1) B] mixes columns of wildly different size
    (rotor speeds in rad/s, A^25), so its plain SVD rank is unreliable. Instead
    grow an orthonormal basis of the Krylov space (the staircase idea): start
    from the unit-normalized columns of B, map the newest directions by A,
    remove their components along the basis (twice, for orthogonality), and
    keep the left singular vectors whose singular value exceeds
    ``rtol * ||A||_2`` (for the start: ``rtol * sigma_max(B normalized)``).
    A direction rejected at that level is reachable only through a gain
    1e9 times below A's own size: numerically not controllable.
    """
    n = A.shape[0]
    a_norm = max(np.linalg.norm(A, 2), np.finfo(float).tiny)
    b = B / np.maximum(np.linalg.norm(B, axis=0), np.finfo(float).tiny)
    u, s, _ = np.linalg.svd(b, full_matrices=False)
    new = u[:, s > rtol * s[0]] if s.size and s[0] > 0 else np.zeros((n, 0))
    basis = new
    while basis.shape[1] < n and new.shape[1] > 0:
        cand = A @ new
        for _ in range(2):
            cand = cand - basis @ (basis.T @ cand)
        u, s, _ = np.linalg.svd(cand, full_matrices=False)
        new = u[:, s > rtol * a_norm]
        basis = np.hstack([basis, new])
    return int(basis.shape[1])


def spectral_radius(A: np.ndarray) -> float:
    """max |eig(A)|."""
    return float(np.max(np.abs(np.linalg.eigvals(A))))


def design_report(config_dir: str | Path | None = None, preset: str | None = None) -> dict:
    """All design figures as a JSON-ready dict (keys as ``tandem-fc design --json``).

    Raises common.config.ConfigError for a missing or invalid configuration.
    """
    vehicle = load_vehicle(config_dir)
    cfg = load_controller_config(config_dir=config_dir, preset=preset)
    dm = discrete_model(vehicle, load_timing(config_dir).control_period_s)
    lqr = LqrController(
        dm, cfg.q_diag, cfg.r_diag, vehicle.rotor_speed_min, vehicle.rotor_speed_max
    )
    mpc = MpcController(dm, cfg, vehicle.rotor_speed_min, vehicle.rotor_speed_max)
    q = dm.trim.q

    def angles_deg(name: str) -> list[float]:
        return [float(np.degrees(q[Q_INDEX[f"{name}{k}"]])) for k in (1, 2)]

    return {
        "trim": {
            "phi_deg": angles_deg("phi"),
            "theta_deg": angles_deg("theta"),
            "psi_deg": angles_deg("psi"),
            "rotor_speed_rad_s": [float(w) for w in dm.trim.u],
            "residual": float(dm.trim.residual),
        },
        "ctrb_rank": controllability_rank(dm.A, dm.B),
        "open_loop_spectral_radius": spectral_radius(dm.A),
        "lqr_spectral_radius": float(lqr.closed_loop_spectral_radius),
        "qp": {key: int(mpc.qp_size[key]) for key in ("variables", "equalities", "inequalities")},
    }


def format_report(report: dict, preset: str | None = None) -> str:
    """The report as human-readable text (several lines)."""
    t = report["trim"]
    lines = [f"tandem-fc design (preset: {preset or 'default'})", "trim:"]
    for k in range(2):
        lines.append(
            f"  quad {k + 1}: phi {t['phi_deg'][k]:+.4f} deg, theta {t['theta_deg'][k]:+.4f} deg,"
            f" psi {t['psi_deg'][k]:+.4f} deg"
        )
    for k in range(2):
        speeds = ", ".join(f"{w:.3f}" for w in t["rotor_speed_rad_s"][4 * k : 4 * k + 4])
        lines.append(f"  quad {k + 1} rotor speeds: {speeds} rad/s")
    lines += [
        f"  residual |qdd|: {t['residual']:.3e}",
        f"controllability rank (A, B): {report['ctrb_rank']} of 26",
        f"open-loop spectral radius: {report['open_loop_spectral_radius']:.10f}",
        f"LQR closed-loop spectral radius: {report['lqr_spectral_radius']:.6f}",
        "QP size: {variables} variables, {equalities} equality rows,"
        " {inequalities} inequality rows".format(**report["qp"]),
    ]
    return "\n".join(lines)
