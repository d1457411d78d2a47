"""OT couplings against independent oracles (brute force, POT's ot.emd)."""

import itertools

import numpy as np
import ot
from hypothesis import given, settings
from hypothesis import strategies as st

from bfref import coupling, se2


def brute_force_cost(x0, x1):
    B = len(x0)
    C = ((x0.reshape(B, 1, -1) - x1.reshape(1, B, -1)) ** 2).sum(-1)
    return min(C[np.arange(B), list(p)].sum() for p in itertools.permutations(range(B)))


@settings(max_examples=40)
@given(B=st.integers(1, 7), seed=st.integers(0, 2**32 - 1))
def test_ot_permutation_equals_brute_force(B, seed):
    rng = np.random.default_rng(seed)
    x0, x1 = rng.standard_normal((2, B, 4, 2))
    perm = coupling.ot_permutation(x0, x1)
    assert sorted(perm) == list(range(B))
    got = ((x0 - x1[perm]) ** 2).sum()
    np.testing.assert_allclose(got, brute_force_cost(x0, x1), rtol=1e-12)


@settings(max_examples=20)
@given(B=st.integers(2, 40), seed=st.integers(0, 2**32 - 1))
def test_ot_cost_agrees_with_pot(B, seed):
    rng = np.random.default_rng(seed)
    x0, x1 = rng.standard_normal((2, B, 8, 2))
    perm = coupling.ot_permutation(x0, x1)
    C = coupling.cost_matrix(x0, x1)
    plan = ot.emd(np.full(B, 1.0 / B), np.full(B, 1.0 / B), C)
    np.testing.assert_allclose(C[np.arange(B), perm].sum() / B, (plan * C).sum(), rtol=1e-9)
    np.testing.assert_allclose(coupling.transport_cost(x0, x1, perm), (plan * C).sum(), rtol=1e-9)


@settings(max_examples=30)
@given(seed=st.integers(0, 2**32 - 1), groups=st.integers(1, 4))
def test_context_ot_stays_in_groups_and_is_optimal_inside(seed, groups):
    rng = np.random.default_rng(seed)
    labels = rng.integers(0, groups, size=12) * 7 + 3  # arbitrary label values
    x0, x1 = rng.standard_normal((2, 12, 5, 2))
    perm = coupling.context_ot_permutation(x0, x1, labels)
    assert sorted(perm) == list(range(12))
    np.testing.assert_array_equal(labels[perm], labels)
    for lab in np.unique(labels):
        idx = np.flatnonzero(labels == lab)
        got = ((x0[idx] - x1[perm[idx]]) ** 2).sum()
        np.testing.assert_allclose(got, oracle_cost(x0[idx], x1[idx]), rtol=1e-9)


def oracle_cost(x0, x1):
    """Optimal total cost by brute force (small sets) or POT's exact solver."""
    B = len(x0)
    if B <= 7:
        return brute_force_cost(x0, x1)
    C = coupling.cost_matrix(x0, x1)
    return (ot.emd(np.ones(B), np.ones(B), C) * C).sum()


def test_context_ot_one_group_equals_global():
    rng = np.random.default_rng(3)
    x0, x1 = rng.standard_normal((2, 9, 3, 2))
    np.testing.assert_allclose(
        coupling.transport_cost(x0, x1, coupling.context_ot_permutation(x0, x1, np.zeros(9))),
        coupling.transport_cost(x0, x1, coupling.ot_permutation(x0, x1)), rtol=1e-12)


@settings(max_examples=30)
@given(seed=st.integers(0, 2**32 - 1), theta=st.floats(-np.pi, np.pi),
       tx=st.floats(-10, 10), ty=st.floats(-10, 10))
def test_ot_cost_invariant_under_rigid_motion(seed, theta, tx, ty):
    rng = np.random.default_rng(seed)
    x0, x1 = rng.standard_normal((2, 10, 6, 2))
    y0, y1 = se2.apply(theta, [tx, ty], x0), se2.apply(theta, [tx, ty], x1)
    c = coupling.transport_cost(x0, x1, coupling.ot_permutation(x0, x1))
    c_moved = coupling.transport_cost(y0, y1, coupling.ot_permutation(y0, y1))
    np.testing.assert_allclose(c_moved, c, rtol=1e-9)


def test_ot_reduces_cost():
    rng = np.random.default_rng(0)
    x0, x1 = rng.standard_normal((2, 32, 4, 2))
    ot_cost = coupling.transport_cost(x0, x1, coupling.ot_permutation(x0, x1))
    assert ot_cost < coupling.transport_cost(x0, x1)
