"""``python -m balance.sweep``: see :mod:`balance.sweep`."""

import sys

from . import main

sys.exit(main())
