"""The applications: the ``jdt`` command line and the per-robot study."""
