"""The harness: scenarios, the 500 Hz trial loop, batches, logs, replay, reports, benchmark, CLI."""
