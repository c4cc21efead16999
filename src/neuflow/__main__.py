"""``python -m neuflow ...``: the same command line as the ``neuflow`` script."""

import sys

from .cli import main

sys.exit(main())
