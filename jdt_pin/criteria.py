r"""Optimisation criteria P(t), integrated over the motion.

* ``"disturbance"``: :math:`P_1 = \sum_i w_i \tau_{d,i}^2` (the paper's P1 when w = 1);
* ``"torque"``: :math:`P_2 = \sum_i w_i \tau_i^2` (the paper's P2 when w = 1);
* a user callable ``f(tau, tau_d) -> P``, vectorised over leading axes of
  arrays shaped (..., nv), [N·m] in, [N^2·m^2] (or any unit) out.

The DP needs P as a function of the independent acceleration at each node.
For the built-in weighted norms it is an exact quadratic. A callable is
sampled at three accelerations per node and replaced by the interpolating
quadratic — exact for any criterion quadratic in the torques; a second-order
model otherwise. The objective reported for a solution always evaluates the
criterion itself along the reconstructed motion.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from .exceptions import JdtPinError, format_choices

#: Built-in criterion names and the torque they weigh.
BUILTIN_CRITERIA = {"disturbance": "tau_d", "torque": "tau"}


class CriterionError(JdtPinError, ValueError):
    """An unknown criterion or bad weights."""


@dataclass(frozen=True)
class Criterion:
    """P = f(tau, tau_d) along the motion.

    Attributes:
        name: ``"disturbance"``, ``"torque"`` or a user name.
        weights: Diagonal weights (nv,) of the built-in norms; None for callables.
        function: The user callable, or None for the built-ins.
    """

    name: str
    weights: np.ndarray | None = None
    function: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None

    @property
    def builtin(self) -> bool:
        """True for the exact quadratic built-ins."""
        return self.function is None

    @property
    def target(self) -> str | None:
        """``"tau_d"`` or ``"tau"`` for the built-ins."""
        return BUILTIN_CRITERIA.get(self.name) if self.builtin else None

    def evaluate(self, tau: np.ndarray, tau_d: np.ndarray) -> np.ndarray:
        """P for torques and disturbance torques shaped (..., nv)."""
        if self.function is not None:
            return np.asarray(self.function(tau, tau_d), dtype=float)
        y = tau_d if self.target == "tau_d" else tau
        return np.sum(self.weights * y * y, axis=-1)

    def to_dict(self) -> dict:
        """Plain-data description (for metadata)."""
        return {
            "name": self.name,
            "weights": None if self.weights is None else self.weights.tolist(),
            "callable": None if self.function is None else getattr(self.function, "__qualname__", repr(self.function)),
        }


def get_criterion(spec, nv: int, weights: Sequence[float] | None = None) -> Criterion:
    """A :class:`Criterion` from a name, a callable, or itself."""
    if isinstance(spec, Criterion):
        return spec
    if callable(spec):
        return Criterion(getattr(spec, "__name__", "custom"), None, spec)
    if spec not in BUILTIN_CRITERIA:
        raise CriterionError(f"unknown criterion {spec!r}; valid choices: {format_choices(BUILTIN_CRITERIA)} or a callable")
    w = np.ones(nv) if weights is None else np.asarray(weights, dtype=float)
    if w.shape != (nv,) or np.any(w < 0) or not np.all(np.isfinite(w)):
        raise CriterionError(f"criterion weights must be {nv} non-negative numbers, got {weights!r}")
    return Criterion(spec, w)
