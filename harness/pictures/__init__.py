"""Pictures derived from a log: geometry, robot visuals, rerun replay and the Foxglove export."""
