"""``python -m harness`` is ``balance-harness``."""

import sys

from harness.cli import main

sys.exit(main())
