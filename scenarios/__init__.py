"""The scenario files shipped with balance-harness, the package data ``balance_harness.scenarios``.

The files are data (TOML, ``docs/scenarios.md``); this module only makes the folder a package so that the
wheel carries them and ``balance-harness run reach_far`` finds them outside a checkout
(:func:`balance_harness.trial.scenario.shipped_scenarios`).
"""
