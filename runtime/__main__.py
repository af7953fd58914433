"""``python -m runtime`` is the ``ehafdd`` command."""

import sys

from .cli import main

sys.exit(main())
