"""``python -m jdt_pin`` runs the ``jdt`` command line."""

import sys

from .app.launcher import main

sys.exit(main())
