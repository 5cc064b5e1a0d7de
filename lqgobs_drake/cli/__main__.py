"""``python -m lqgobs_drake.cli``: the ``lqgobs`` command."""

import sys

from .parser import main

sys.exit(main())
