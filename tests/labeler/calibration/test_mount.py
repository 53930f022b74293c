"""mount.py's algebra against finite differences: the eye-in-hand chain Jacobian, the readable frames of the
standard deviations, and the named transforms of both mounts."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from armsight.labeler.calibration.mount import (
    EYE_IN_HAND,
    EYE_TO_HAND,
    adjoint,
    camera_base,
    chain_jacobian,
    chain_pose,
    from_unknowns,
    readable_jacobian,
    unknowns,
)
from armsight.labeler.transforms import invert, make_transform, matrix_from_rotvec, rotvec_from_matrix

RNG = np.random.default_rng(3)


def _pose() -> np.ndarray:
    return make_transform(matrix_from_rotvec(RNG.normal(0, 1, 3)), RNG.normal(0, 0.5, 3))


def _exp(xi: np.ndarray) -> np.ndarray:
    return gtsam.Pose3.Expmap(xi).matrix()


def _body_log(T0: np.ndarray, T: np.ndarray) -> np.ndarray:
    dT = invert(T0) @ T
    return np.concatenate([rotvec_from_matrix(dT[:3, :3]), dT[:3, 3]])


def test_adjoint_moves_a_twist_across_a_pose():
    T, xi = _pose(), RNG.normal(0, 0.1, 6)
    np.testing.assert_allclose(T @ _exp(xi) @ invert(T), _exp(adjoint(T) @ xi), atol=1e-12)


@pytest.mark.parametrize("mount", [EYE_TO_HAND, EYE_IN_HAND])
def test_chain_jacobian_matches_finite_differences(mount):
    T_bf, J = _pose(), RNG.normal(0, 1, (6, 4))
    A0, h = chain_pose(mount, T_bf), 1e-6
    fd = np.column_stack([(_body_log(A0, chain_pose(mount, T_bf @ _exp(J @ (h * e))))
                           - _body_log(A0, chain_pose(mount, T_bf @ _exp(J @ (-h * e))))) / (2 * h)
                          for e in np.eye(4)])
    np.testing.assert_allclose(chain_jacobian(mount, T_bf, J), fd, atol=1e-7)


@pytest.mark.parametrize("mount", [EYE_TO_HAND, EYE_IN_HAND])
def test_readable_jacobian_maps_to_the_named_transforms(mount):
    """A body perturbation of X, Y moves the named camera pose (T_camera_base / T_flange_camera) and target pose
    by what readable_jacobian says: rotation as a left perturbation, translation of the origin."""
    X, Y, h = _pose(), _pose(), 1e-6
    D = readable_jacobian(mount, X, Y)
    names = list(unknowns(mount, X, Y))

    def readable(xi):
        named = unknowns(mount, X @ _exp(xi[:6]), Y @ _exp(xi[6:]))
        out = []
        for name in names:
            T, T0 = named[name], unknowns(mount, X, Y)[name]
            out += [rotvec_from_matrix(T[:3, :3] @ T0[:3, :3].T), T[:3, 3] - T0[:3, 3]]
        return np.concatenate(out)

    fd = np.column_stack([(readable(h * e) - readable(-h * e)) / (2 * h) for e in np.eye(12)])
    np.testing.assert_allclose(D, fd, atol=1e-6)


def test_named_transforms_round_trip_and_the_hand_camera_follows_the_flange():
    X, Y, T_bf = _pose(), _pose(), _pose()
    for mount in (EYE_TO_HAND, EYE_IN_HAND):
        X2, Y2 = from_unknowns(mount, unknowns(mount, X, Y))
        np.testing.assert_allclose(X2, X, atol=1e-12)
        np.testing.assert_allclose(Y2, Y, atol=1e-12)
    assert np.array_equal(camera_base(EYE_TO_HAND, X, T_bf), X)
    T_fc = unknowns(EYE_IN_HAND, X, Y)["T_flange_camera"]
    np.testing.assert_allclose(camera_base(EYE_IN_HAND, X, T_bf), invert(T_bf @ T_fc), atol=1e-12)
    with pytest.raises(ValueError, match="mount must be one of"):
        chain_pose("eye-in-hand", T_bf)
