r"""Optimisation criteria P(t), integrated over the motion — or, for the peak criteria, its worst instant.

* ``"disturbance"``: :math:`P_1 = \sum_i w_i \tau_{d,i}^2` (the paper's P1 when w = 1);
* ``"torque"``: :math:`P_2 = \sum_i w_i \tau_i^2` (the paper's P2 when w = 1);
* ``"peak_disturbance"``, ``"peak_torque"``: the same P1 or P2, but the
  objective is its largest value over the samples, max_k P(t_k) [N²·m²]
  (k < N, the rows the integral sums), which the DP minimises by a max-plus
  recursion (:mod:`jdt_pin.dp.backend_nd`); a smooth local optimiser cannot
  take it directly, so these results are not polished;
* a user callable ``f(tau, tau_d) -> P``, vectorised over leading axes of
  arrays shaped (..., nv), [N·m] in, [N^2·m^2] (or any unit) out.

The DP needs P as a function of the independent acceleration at each node:
:meth:`Criterion.quadratic` gives its coefficients. For the built-in
weighted norms P is an exact quadratic. A callable is sampled at
1 + 2r + r(r-1)/2 accelerations per node (0, ±e_i, e_i + e_j) and replaced by
the interpolating quadratic — exact for any criterion quadratic in the
torques; a second-order model otherwise. The objective reported for a
solution always evaluates the criterion itself along the reconstructed motion.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from ..errors import CriterionError, format_choices
from ..redundancy.polynomial import NodePolynomial

#: Built-in criterion names and the torque they weigh.
BUILTIN_CRITERIA = {"disturbance": "tau_d", "torque": "tau", "peak_disturbance": "tau_d", "peak_torque": "tau"}
#: The built-in criteria whose objective is the worst instant max_k P(t_k), not the integral.
PEAK_CRITERIA = ("peak_disturbance", "peak_torque")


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
    def peak(self) -> bool:
        """True when the objective is max_k P(t_k) (:data:`PEAK_CRITERIA`), not ∫P dt."""
        return self.name in PEAK_CRITERIA and self.builtin

    def objective(self, P: np.ndarray, dt: float) -> float:
        """The objective of P at the samples (N + 1,): the left-rectangle ∫P dt, or max_k P for a peak criterion.

        Both leave the last row (at rest at T) out.
        """
        P = np.asarray(P, dtype=float)[:-1]
        return float(np.max(P)) if self.peak else float(np.sum(P) * dt)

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

    def quadratic(self, poly: NodePolynomial, W: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        r"""P at n nodes and every independent velocity of ``W`` (n_vel, r), as a quadratic in the acceleration u.

        P(u) = p0 + p1·u + uᵀ p2 u with p0 (n, n_vel), p1 (n, n_vel, r),
        p2 (n, n_vel, r, r); ``poly`` holds the n nodes (one leading axis).
        Exact for the built-ins; a callable is fitted through samples (module docstring).
        """
        if self.function is None:
            return poly.weighted_square(self.target, self.weights, W)
        n, n_vel, r = poly.v0.shape[0], W.shape[0], W.shape[1]

        def sample(u):
            return self.evaluate(poly.on_velocity_grid("tau", W, u), poly.on_velocity_grid("tau_d", W, u))

        eye = np.eye(r)
        p0 = sample(np.zeros(r))
        plus = [sample(eye[d]) for d in range(r)]
        minus = [sample(-eye[d]) for d in range(r)]
        p1 = np.empty((n, n_vel, r))
        p2 = np.empty((n, n_vel, r, r))
        for d in range(r):
            p1[..., d] = 0.5 * (plus[d] - minus[d])
            p2[..., d, d] = 0.5 * (plus[d] + minus[d]) - p0
        for d in range(r):
            for e in range(d + 1, r):
                both = sample(eye[d] + eye[e])
                rest = both - p0 - p1[..., d] - p1[..., e] - p2[..., d, d] - p2[..., e, e]
                p2[..., d, e] = p2[..., e, d] = 0.5 * rest
        return p0, p1, p2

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
    if not isinstance(spec, str) or spec not in BUILTIN_CRITERIA:
        raise CriterionError(f"unknown criterion {spec!r}; valid choices: {format_choices(BUILTIN_CRITERIA)} "
                             "or a callable")
    try:
        w = np.ones(nv) if weights is None else np.asarray(weights, dtype=float)
    except (TypeError, ValueError):
        w = None
    if w is None or w.shape != (nv,) or np.any(w < 0) or not np.all(np.isfinite(w)):
        raise CriterionError(f"criterion weights must be {nv} non-negative numbers, got {weights!r}")
    return Criterion(spec, w)
