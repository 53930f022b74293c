"""labeler.transforms helpers that carry numerics of their own."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from armsight.labeler.transforms import nearest_rotation


def test_nearest_rotation_of_a_noisy_rotation_is_the_closest_proper_rotation():
    rng = np.random.default_rng(3)
    candidates = Rotation.random(200, random_state=4).as_matrix()
    for k in range(5):
        R_true = Rotation.random(random_state=10 + k).as_matrix()
        M = R_true + rng.normal(0, 0.05, (3, 3))
        R = nearest_rotation(M)
        np.testing.assert_allclose(R @ R.T, np.eye(3), rtol=0, atol=1e-12)
        assert abs(np.linalg.det(R) - 1) < 1e-12
        d = np.linalg.norm(M - R)
        # no other rotation is closer: the rotation the noise was added to, small turns of R, random ones
        nearby = [R @ Rotation.from_rotvec(v).as_matrix() for v in rng.normal(0, 1e-3, (50, 3))]
        for other in [R_true, *nearby, *candidates]:
            assert d <= np.linalg.norm(M - other) + 1e-12


def test_nearest_rotation_keeps_a_rotation_and_never_returns_a_reflection():
    R = Rotation.from_rotvec([0.3, -1.1, 2.0]).as_matrix()
    np.testing.assert_allclose(nearest_rotation(R), R, rtol=0, atol=1e-12)
    mirrored = R @ np.diag([1.0, 1.0, -1.0])             # det -1: the closest orthogonal matrix is itself
    P = nearest_rotation(mirrored)
    assert abs(np.linalg.det(P) - 1) < 1e-12
    np.testing.assert_allclose(P @ P.T, np.eye(3), rtol=0, atol=1e-12)


def test_nearest_rotation_of_a_sum_is_the_chordal_mean():
    """The projection of summed rotations: for rotations about one axis it is the mean angle."""
    angles = np.radians([10.0, 25.0, 40.0])
    Rs = Rotation.from_rotvec(np.outer(angles, [0, 0, 1])).as_matrix()
    np.testing.assert_allclose(nearest_rotation(Rs.sum(axis=0)),
                               Rotation.from_rotvec([0, 0, np.radians(25.0)]).as_matrix(), rtol=0, atol=1e-12)
