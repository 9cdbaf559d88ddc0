"""``python -m ilp.cli``: the ``ilp`` command, as the console script runs it."""

import sys

from ilp.cli import main

sys.exit(main())
