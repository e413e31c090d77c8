"""``python -m jdt_pin`` runs the ``jdt`` command line."""

import sys

from .cli import main

sys.exit(main())
