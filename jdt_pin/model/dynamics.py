r"""The independent-joint-control split of the rigid-body dynamics.

Under independent joint control each joint servo assumes a constant load
inertia :math:`\hat D_{ii}`; everything else is a *disturbance torque*
(paper eqs. 1-4):

.. math::

    \tau = D(q)\,\ddot q + C(q,\dot q)\,\dot q + g(q)
         = \hat D \odot \ddot q + \tau_d,
    \qquad
    \tau_d = \underbrace{(D(q) - \operatorname{diag}\hat D)\,\ddot q}_{\text{inertia variation}}
           + \underbrace{C(q,\dot q)\,\dot q}_{\text{Coriolis/centrifugal}}
           + \underbrace{g(q)}_{\text{gravity}}.

:math:`\hat D_{ii}` is the part of :math:`D_{ii}(q)` that does not depend on
``q`` (paper eq. 3), computed exactly by :func:`constant_inertia`. All torques
come from Pinocchio's RNEA; nothing here re-derives the dynamics.
"""

from __future__ import annotations

import functools
import itertools
import os
from typing import NamedTuple

import numpy as np
import pinocchio as pin
from threadpoolctl import threadpool_limits

from ..errors import ArgumentError, InertiaError
from .joints import joint_kind

#: Angles [rad] at which revolute coordinates are sampled: the mean of a
#: trigonometric polynomial of frequency <= 2 over these 3 points is its
#: constant term exactly.
_REVOLUTE_NODES = np.array([0.0, 2.0 * np.pi / 3.0, 4.0 * np.pi / 3.0])
#: Two-point Gauss-Legendre nodes on [-1, 1]: exact means of polynomials of
#: degree <= 3, hence of D_ii's (at most quadratic) dependence on a prismatic joint.
_PRISMATIC_NODES = np.array([-1.0, 1.0]) / np.sqrt(3.0)
#: Refuse to sample more inertia matrices than this for one joint.
_MAX_SAMPLES = 3**12


class DisturbanceTerms(NamedTuple):
    """The torque split at one state or a batch of states.

    Every field has shape (nv,) for one state, (N, nv) for a batch, in
    [N·m] (revolute) or [N] (prismatic).
    """

    torque: np.ndarray
    """Total joint torque :math:`\\tau` (RNEA)."""
    constant_inertia_torque: np.ndarray
    """What the servo expects, :math:`\\hat D \\odot \\ddot q`."""
    inertia_variation: np.ndarray
    """:math:`(D(q) - \\operatorname{diag}\\hat D)\\,\\ddot q`: coupling and varying inertia."""
    coriolis: np.ndarray
    """Coriolis and centrifugal torque :math:`C(q,\\dot q)\\dot q`."""
    gravity: np.ndarray
    """Gravity torque :math:`g(q)` (zero when the model has no gravity)."""
    disturbance: np.ndarray
    """Disturbance torque :math:`\\tau_d = \\tau - \\hat D \\odot \\ddot q`."""


def inertia_matrix(model: pin.Model, data: pin.Data, q: np.ndarray) -> np.ndarray:
    """Joint-space inertia matrix D(q) (nv, nv) [kg·m^2, kg·m, kg]: CRBA, both triangles filled."""
    M = pin.crba(model, data, np.asarray(q, dtype=float))  # a fresh array, upper triangle filled
    lower = _strict_lower(model.nv)
    M[lower] = M.T[lower]
    return M


@functools.cache
def _strict_lower(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Indices of the strict lower triangle of an (n, n) matrix (np.triu costs ~15 µs a call at this size)."""
    return np.tril_indices(n, -1)


def constant_inertia(model: pin.Model) -> np.ndarray:
    r"""Configuration-independent part :math:`\hat D_{ii}` of each diagonal entry (nv,).

    :math:`D_{ii}(q)` depends only on the joints below joint *i* in the tree
    (not on joint *i* itself). For a revolute or continuous joint it is a
    trigonometric polynomial of frequency at most 2 in that joint's angle, so
    its constant term is the exact mean over the 3 angles 0, 2π/3, 4π/3. For a
    prismatic joint, :math:`D_{ii}` is a polynomial of degree at most 2 in the
    displacement and jdt_pin *defines* its constant part as the mean over the
    joint's position limits, computed exactly by 2-point Gauss-Legendre
    quadrature. The result is the mean over the tensor grid of these nodes.

    Units: [kg·m^2] for revolute joints, [kg] for prismatic ones.

    Raises:
        InertiaError: A prismatic joint below joint *i* has no finite limits
            (its mean would be undefined), or the grid is too large.
    """
    data = model.createData()
    q0 = pin.neutral(model)
    d_hat = np.empty(model.nv)
    for j in range(1, model.njoints):
        i = model.joints[j].idx_v
        below = [k for k in model.subtrees[j] if k != j]
        axes = [_sample_nodes(model, k) for k in below]
        n_samples = int(np.prod([len(a) for a in axes])) if axes else 1
        if n_samples > _MAX_SAMPLES:
            raise InertiaError(
                f"joint {model.names[j]!r} has {len(below)} joints below it: the "
                f"constant-inertia grid would need {n_samples} samples (limit {_MAX_SAMPLES})"
            )
        total = 0.0
        for values in itertools.product(*axes) if axes else [()]:
            dq = np.zeros(model.nv)
            for k, value in zip(below, values):
                dq[model.joints[k].idx_v] = value
            q = pin.integrate(model, q0, dq)
            total += pin.crba(model, data, q)[i, i]
        d_hat[i] = total / n_samples
    return d_hat


def _sample_nodes(model: pin.Model, joint_id: int) -> np.ndarray:
    joint = model.joints[joint_id]
    if joint_kind(model, joint_id) != "prismatic":
        return _REVOLUTE_NODES
    lo = model.lowerPositionLimit[joint.idx_q]
    hi = model.upperPositionLimit[joint.idx_q]
    if not (np.isfinite(lo) and np.isfinite(hi) and hi > lo):
        raise InertiaError(
            f"prismatic joint {model.names[joint_id]!r} has limits [{lo}, {hi}] m: the "
            "constant inertia of the joints above it is the mean over its limit range, "
            "so give it finite limits (lower < upper) in the URDF"
        )
    return 0.5 * (lo + hi) + 0.5 * (hi - lo) * _PRISMATIC_NODES


def default_threads() -> int:
    """Threads a batched call uses by default: the cores this process may run on, within the thread limits set."""
    try:
        cores = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not on Linux
        cores = os.cpu_count() or 1
    for name in ("NUMBA_NUM_THREADS", "OMP_NUM_THREADS"):
        value = os.environ.get(name, "")
        if value.isdigit() and int(value) > 0:
            cores = min(cores, int(value))
    return max(1, min(cores, 8))


#: Decorator: the function runs with NumPy's BLAS on one thread. The solver's BLAS calls are small
#: (a few rows), and OpenBLAS's threads spin after each one, taking the cores from Pinocchio's
#: ``rneaInParallel`` (OpenMP) that runs between them: measured on a 2-core machine, an r = 2 polish
#: on exact node data spent 2.8 ms per batch of 500 RNEA calls with BLAS threaded and 0.3 ms without.
serial_blas = threadpool_limits.wrap(limits=1, user_api="blas")

#: Batches of fewer states go through a loop of ``pin.rnea`` rather than ``rneaInParallel`` (measured on a
#: 2-core machine: 24 states 0.03 ms in parallel, 0.07 ms in a loop, when the cores are free; a stage's few
#: exact edge nodes, built while the DP's kernel threads run, took 1.3 ms in parallel; docs/benchmarks.md).
SERIAL_BATCH = 64


class DisturbanceModel:
    """Evaluates :class:`DisturbanceTerms` for single states and batches.

    Batches of :data:`SERIAL_BATCH` states or more go through Pinocchio's
    ``rneaInParallel`` (OpenMP, one model/data per thread), smaller ones a loop
    of ``pin.rnea``.

    Args:
        model: Pinocchio model with the gravity to use.
        num_threads: Threads for batched calls (default: the cores this process may use — its CPU
            affinity, and at most ``NUMBA_NUM_THREADS`` or ``OMP_NUM_THREADS`` when set — at most 8).
        gravity_fed_forward: The servos feed the gravity torque g(q) forward, so
            it is no disturbance: ``disturbance`` then excludes it (the
            ``gravity`` field still holds g(q)). Default False: the paper's
            definition, gravity included.
    """

    def __init__(self, model: pin.Model, num_threads: int | None = None, gravity_fed_forward: bool = False) -> None:
        self.model = model
        self.gravity_fed_forward = bool(gravity_fed_forward)
        self.constant_inertia = constant_inertia(model)
        self.has_gravity = bool(np.any(model.gravity.linear != 0.0))
        self.model_no_gravity = pin.Model(model)
        self.model_no_gravity.gravity = pin.Motion.Zero()
        self.num_threads = num_threads or default_threads()
        self._data = model.createData()
        self._data_no_gravity = self.model_no_gravity.createData()
        self._pools: tuple[pin.ModelPool, pin.ModelPool] | None = None

    def terms(self, q, v, a) -> DisturbanceTerms:
        """Torque split at states ``q`` (nq,) or (N, nq), ``v``, ``a`` (nv,) or (N, nv)."""
        q = np.asarray(q, dtype=float)
        v = np.asarray(v, dtype=float)
        a = np.asarray(a, dtype=float)
        single = q.ndim == 1
        q2, v2, a2 = (np.atleast_2d(x) for x in (q, v, a))
        n = q2.shape[0]
        if q2.shape != (n, self.model.nq) or v2.shape != (n, self.model.nv) or a2.shape != (n, self.model.nv):
            raise ArgumentError(
                f"expected q (N, {self.model.nq}), v and a (N, {self.model.nv}); got "
                f"{q.shape}, {v.shape}, {a.shape}"
            )
        zeros = np.zeros_like(v2)
        if single:
            inertial = pin.rnea(self.model_no_gravity, self._data_no_gravity, q, np.zeros_like(v), a)[None].copy()
            coriolis = pin.rnea(self.model_no_gravity, self._data_no_gravity, q, v, np.zeros_like(a))[None].copy()
            gravity = (
                pin.computeGeneralizedGravity(self.model, self._data, q)[None].copy()
                if self.has_gravity
                else np.zeros_like(zeros)
            )
        else:
            inertial = self._batch_rnea(False, q2, zeros, a2)
            coriolis = self._batch_rnea(False, q2, v2, zeros)
            gravity = self._batch_rnea(True, q2, zeros, zeros) if self.has_gravity else zeros.copy()
        constant = a2 * self.constant_inertia
        variation = inertial - constant
        torque = inertial + coriolis + gravity
        disturbance = variation + coriolis + (0.0 if self.gravity_fed_forward else gravity)
        fields = (torque, constant, variation, coriolis, gravity, disturbance)
        if single:
            fields = tuple(f[0] for f in fields)
        return DisturbanceTerms(*fields)

    def gravity_torque(self, q) -> np.ndarray:
        """g(q) [N·m or N] for configurations (N, nq): (N, nv), zero without gravity."""
        q = np.atleast_2d(np.asarray(q, dtype=float))
        zeros = np.zeros((q.shape[0], self.model.nv))
        if not self.has_gravity:
            return zeros
        return self._batch_rnea(True, q, zeros, zeros).reshape(zeros.shape)

    def torque(self, q, v, a) -> np.ndarray:
        """Joint torque from RNEA (with the model's gravity) for one state or a batch (N, ...)."""
        q = np.asarray(q, dtype=float)
        if q.ndim == 1:
            return pin.rnea(self.model, self._data, q, np.asarray(v, dtype=float), np.asarray(a, dtype=float)).copy()
        return self._batch_rnea(True, q, np.asarray(v, dtype=float), np.asarray(a, dtype=float))

    def _get_pools(self) -> tuple[pin.ModelPool, pin.ModelPool]:
        if self._pools is None:
            self._pools = (
                pin.ModelPool(self.model, self.num_threads),
                pin.ModelPool(self.model_no_gravity, self.num_threads),
            )
        return self._pools

    def _batch_rnea(self, gravity: bool, q, v, a) -> np.ndarray:
        """RNEA (N, nv) of N states, with the model's gravity or without: in parallel, or serially when small.

        Below :data:`SERIAL_BATCH` states a Python loop: OpenMP's parallel region waits for a core for
        each of its threads, which the DP's kernel threads hold while a stage's node data are built.
        """
        if q.shape[0] < SERIAL_BATCH:
            model, data = (self.model, self._data) if gravity else (self.model_no_gravity, self._data_no_gravity)
            out = np.empty((q.shape[0], self.model.nv))
            for i in range(q.shape[0]):
                out[i] = pin.rnea(model, data, q[i], v[i], a[i])
            return out
        tau = pin.rneaInParallel(
            self.num_threads,
            self._get_pools()[0 if gravity else 1],
            np.asfortranarray(q.T),
            np.asfortranarray(v.T),
            np.asfortranarray(a.T),
        )
        return np.ascontiguousarray(np.asarray(tau).T)
