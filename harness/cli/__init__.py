"""The command line: ``balance-harness <command>`` (also ``python -m balance_harness``)."""
