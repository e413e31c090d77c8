"""Local (instantaneous) redundancy resolution schemes: what a user would run instead of a global search.

Below the DP in the pipeline, because the DP's seeds (:mod:`jdt_pin.dp.seeds`) start from their motions.
"""

from .local import METHODS, local_acceleration, run_baseline

__all__ = ["METHODS", "local_acceleration", "run_baseline"]
