"""``python -m balance_harness`` is ``balance-harness``."""

import sys

from balance_harness.cli.main import main

sys.exit(main())
