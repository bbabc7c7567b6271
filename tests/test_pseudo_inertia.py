"""Pseudo-inertia maps (eqs. 3-5) against Pinocchio's PseudoInertia and closed forms."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from daemon.control.pseudo_inertia import (
    l_to_L,
    min_eigenvalue,
    parameters,
    pseudo_distance,
    pseudo_inertia,
)

finite = st.floats(-1e3, 1e3, allow_nan=False)
# Pinocchio's layout [[Sigma, h], [h^T, m]] -> the paper's [[m, h^T], [h, Sigma]]
PERM = [3, 0, 1, 2]


def test_phi_matches_pinocchio_pseudo_inertia(nominal) -> None:
    for i in range(1, 8):
        pi = nominal.model.inertias[i].toDynamicParameters()
        oracle = pin.PseudoInertia.FromDynamicParameters(pi).toMatrix()[np.ix_(PERM, PERM)]
        np.testing.assert_allclose(pseudo_inertia(pi), oracle, atol=1e-15)


@given(arrays(float, 10, elements=finite))
def test_phi_inverse_round_trips(pi: np.ndarray) -> None:
    np.testing.assert_allclose(parameters(pseudo_inertia(pi)), pi, atol=1e-9)


@given(arrays(float, 10, elements=finite), arrays(float, 10, elements=finite))
def test_trace_of_pi_times_l_map_equals_inner_product(pi: np.ndarray, l: np.ndarray) -> None:
    P, L = pseudo_inertia(pi), l_to_L(l)
    assert np.allclose(L, L.T)
    assert abs(np.trace(P @ L) - pi @ l) <= 1e-9 * (1 + np.abs(pi).sum() * np.abs(l).sum())


def test_batched_maps_equal_per_link_maps(rng) -> None:
    pis = rng.normal(size=(7, 10))
    np.testing.assert_allclose(pseudo_inertia(pis)[3], pseudo_inertia(pis[3]))
    np.testing.assert_allclose(l_to_L(pis)[5], l_to_L(pis[5]))


def test_pseudo_distance_closed_form_for_scaled_link(nominal) -> None:
    pi = nominal.pi_nominal[60:70]
    assert abs(pseudo_distance(pi, pi)) < 1e-12
    for c in (0.5, 2.0, 10.0):
        # D_M(pi, c pi) = log(c^4) + 4/c - 4
        expected = 4 * np.log(c) + 4 / c - 4
        assert abs(pseudo_distance(pi, c * pi) - expected) < 1e-9


def test_nominal_links_are_physically_consistent(nominal) -> None:
    assert min_eigenvalue(nominal.pi_nominal) > 0
    bad = nominal.pi_nominal.copy()
    bad[60] = -0.1  # negative mass
    assert min_eigenvalue(bad) < 0
