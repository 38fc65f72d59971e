"""tandem-fc: the 5 Hz flight controller (paper model, MPC / LQR, modes, failsafes)."""
