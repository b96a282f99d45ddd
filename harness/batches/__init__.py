"""Batches: paired trials over a grid, resumable journals, the local and Ray executors."""
