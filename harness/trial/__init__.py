"""The trial: the scenario, the trial spec and seeds, the 500 Hz loop and the true robot."""
