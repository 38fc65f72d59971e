"""tandem-gcs: ground station CLI, trajectories, mission upload, recorder, reports, launcher."""
