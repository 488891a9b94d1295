"""``python -m train_advisory``: the command line."""

import sys

from train_advisory.app.cli import main

sys.exit(main())
