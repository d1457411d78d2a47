"""Exactness of the joint-space (q1-shift) canonicalization in bfref.joint."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bfref import joint

angles = st.floats(-3.0, 3.0, allow_nan=False)


def _dyadic(rng, shape, bits=20):
    """Angles on the grid 2^-bits in [-3, 3]: sums and differences of them are exact."""
    return np.round(rng.uniform(-3.0, 3.0, shape) * 2.0**bits) / 2.0**bits


@given(seed=st.integers(0, 2**32 - 1), B=st.integers(1, 4), N=st.integers(1, 6))
@settings(max_examples=40, deadline=None)
def test_start_is_zero_and_other_joints_bit_exact(seed, B, N):
    rng = np.random.default_rng(seed)
    q = rng.uniform(-3, 3, (B, N, 7))
    q_start = q[:, 0]
    qc = joint.canonicalize(q, q_start)
    assert np.all(qc[:, 0, 0] == 0.0)
    np.testing.assert_array_equal(qc[..., 1:], q[..., 1:])
    np.testing.assert_allclose(joint.decanonicalize(qc, q_start), q, rtol=0, atol=1e-15 * 4)


@given(seed=st.integers(0, 2**32 - 1), k=st.integers(-8, 8))
@settings(max_examples=40, deadline=None)
def test_shift_invariance_bit_exact_on_dyadic_grid(seed, k):
    rng = np.random.default_rng(seed)
    q = _dyadic(rng, (3, 5, 7))
    q_start = _dyadic(rng, (3, 7))
    alpha = k * 0.25
    a = joint.canonicalize(q, q_start)
    b = joint.canonicalize(joint.shift_q1(q, alpha), joint.shift_q1(q_start, alpha))
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(joint.decanonicalize(a, q_start), q)


@given(seed=st.integers(0, 2**32 - 1), alpha=angles)
@settings(max_examples=40, deadline=None)
def test_shift_invariance_continuous(seed, alpha):
    rng = np.random.default_rng(seed)
    q = rng.uniform(-3, 3, (2, 4, 7))
    q_start = rng.uniform(-3, 3, (2, 7))
    a = joint.canonicalize(q, q_start)
    b = joint.canonicalize(joint.shift_q1(q, alpha), joint.shift_q1(q_start, alpha))
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(a[..., 1:], b[..., 1:])


def test_goal_canon_and_velocities():
    qs, qg = np.array([1.0, 0.5, 0.0]), np.array([2.5, -0.5, 1.0])
    np.testing.assert_array_equal(joint.goal_canon(qs, qg), [1.5, -0.5, 1.0])
    v = np.arange(6.0).reshape(2, 3)
    np.testing.assert_array_equal(joint.velocity_to_canon(v, qs), v)
    np.testing.assert_array_equal(joint.velocity_to_world(v, qs), v)


@given(seed=st.integers(0, 2**32 - 1), q1=angles, alpha=angles)
@settings(max_examples=40, deadline=None)
def test_points_and_boxes_rotate_with_the_scene(seed, q1, alpha):
    """Turning points by alpha and the start by alpha leaves canonical points unchanged; an
    independent oracle: the rotation matrix built from the angle difference."""
    rng = np.random.default_rng(seed)
    p = rng.uniform(-1, 1, (10, 3))
    c, s = np.cos(alpha), np.sin(alpha)
    p_rot = p.copy()
    p_rot[:, 0], p_rot[:, 1] = c * p[:, 0] - s * p[:, 1], s * p[:, 0] + c * p[:, 1]
    a = joint.points_to_canon(p, q1)
    b = joint.points_to_canon(p_rot, q1 + alpha)
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(a[:, 2], p[:, 2])
    R = np.array([[np.cos(-q1), -np.sin(-q1)], [np.sin(-q1), np.cos(-q1)]])
    np.testing.assert_allclose(a[:, :2], p[:, :2] @ R.T, rtol=0, atol=1e-12)
    np.testing.assert_allclose(joint.points_to_world(a, q1), p, rtol=0, atol=1e-12)
    boxes = np.hstack([p[:3], rng.uniform(0.1, 0.2, (3, 3)), rng.uniform(-1, 1, (3, 1))])
    bc = joint.boxes_to_canon(boxes, q1)
    np.testing.assert_allclose(bc[:, :3], a[:3], rtol=0, atol=0)
    np.testing.assert_array_equal(bc[:, 3:6], boxes[:, 3:6])
    np.testing.assert_allclose(bc[:, 6], boxes[:, 6] - q1, rtol=0, atol=0)


def test_identity_at_zero_is_exact():
    p = np.random.default_rng(0).uniform(-1, 1, (5, 3))
    np.testing.assert_array_equal(joint.points_to_canon(p, 0.0), p)


def test_q1_limits_canon_contains_zero_for_a_start_within_limits():
    lo, hi = joint.q1_limits_canon(np.array([[1.0, 0.0], [-2.0, 0.3]]), -2.9671, 2.9671)
    assert np.all(lo <= 0) and np.all(hi >= 0)
    np.testing.assert_allclose(hi - lo, 2 * 2.9671, rtol=0, atol=1e-15)


def test_bad_inputs_raise_one_line_errors():
    with pytest.raises(ValueError, match="task batch shape"):
        joint.canonicalize(np.zeros((3, 5, 7)), np.zeros((2, 7)))
    with pytest.raises(ValueError, match="last dimension"):
        joint.canonicalize(np.zeros((5, 7)), np.zeros(6))
    with pytest.raises(ValueError, match="lower < upper"):
        joint.q1_limits_canon(np.zeros(7), 1.0, -1.0)
    with pytest.raises(ValueError, match="boxes must have shape"):
        joint.boxes_to_canon(np.zeros((2, 6)), 0.0)
