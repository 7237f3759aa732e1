"""``python -m spinectl.cli``: the same as the ``spinectl`` command."""

import sys

from . import main

sys.exit(main())
