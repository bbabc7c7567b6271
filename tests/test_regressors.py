"""Regressors against Pinocchio's RNEA, CRBA and Coriolis matrix (independent oracles)."""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from daemon.control.model import NominalModel
from daemon.control.regressors import Regressors


def _states(rng: np.random.Generator, n: int = 5):
    for _ in range(n):
        yield (rng.uniform(-2, 2, 7), rng.uniform(-2, 2, 7), rng.uniform(-3, 3, 7),
               rng.uniform(-3, 3, 7))


def test_regressor_times_parameters_is_rnea(nominal: NominalModel, rng) -> None:
    reg = Regressors(nominal)
    oracle = pin.buildModelFromMJCF(str(__import__("protocol.robot").robot.LWR4PLUS_XML))
    od = oracle.createData()
    for q, dq, ddq, _ in _states(rng):
        tau = pin.rnea(oracle, od, q, dq, ddq)
        np.testing.assert_allclose(reg.Y(q, dq, ddq) @ nominal.pi_nominal, tau, atol=1e-10)


def test_regressor_shape_is_7_by_70(nominal: NominalModel) -> None:
    assert Regressors(nominal).Y(np.zeros(7), np.zeros(7), np.zeros(7)).shape == (7, 70)


def test_slotine_li_regressor_uses_christoffel_coriolis(nominal: NominalModel, rng) -> None:
    reg = Regressors(nominal)
    model = nominal.model
    data = model.createData()
    for q, dq, dq_r, ddq_r in _states(rng):
        M = pin.crba(model, data, q)
        M = np.triu(M) + np.triu(M, 1).T
        C = pin.computeCoriolisMatrix(model, data, q, dq)
        g = pin.computeGeneralizedGravity(model, data, q)
        expected = M @ ddq_r + C @ dq_r + g
        np.testing.assert_allclose(
            reg.slotine_li(q, dq, dq_r, ddq_r) @ nominal.pi_nominal, expected, atol=1e-9
        )


def test_naive_regressor_with_reference_velocity_is_not_slotine_li(nominal, rng) -> None:
    """The pitfall: Y(q, dq_r, ddq_r) gives C(q, dq_r) dq_r, not C(q, dq) dq_r."""
    reg = Regressors(nominal)
    q, dq, dq_r, ddq_r = next(_states(rng))
    naive = reg.Y(q, dq_r, ddq_r) @ nominal.pi_nominal
    right = reg.slotine_li(q, dq, dq_r, ddq_r) @ nominal.pi_nominal
    assert np.abs(naive - right).max() > 1e-2


def test_mdot_minus_2c_is_skew_symmetric(nominal: NominalModel, rng) -> None:
    model = nominal.model
    data = model.createData()
    h = 1e-6
    for q, dq, _, _ in _states(rng):
        Mp = nominal.mass_matrix(q + h * dq)
        Mm = nominal.mass_matrix(q - h * dq)
        m_dot = (Mp - Mm) / (2 * h)  # finite-difference oracle for dM/dt along dq
        C = pin.computeCoriolisMatrix(model, data, q, dq)
        N = m_dot - 2 * C
        np.testing.assert_allclose(N, -N.T, atol=1e-6)
        x = rng.normal(size=7)
        assert abs(x @ N @ x) < 1e-6


def test_regressor_calls_return_fresh_arrays(nominal: NominalModel, rng) -> None:
    """Regressors keeps Pinocchio's result across calls without a copy: the bindings return by
    value, so a later call must not overwrite an earlier result."""
    reg = Regressors(nominal)
    q, dq, ddq, _ = next(_states(rng))
    first = reg.Y(q, dq, ddq)
    kept = first.copy()
    reg.Y(-q, 2 * dq, -ddq)
    pin.computeKineticEnergyRegressor(nominal.model, nominal.data, q, dq)
    np.testing.assert_array_equal(first, kept)
