"""FK against joint positions computed independently from the URDF's joint origins (no Pinocchio)."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np
import pytest

from armsight.labeler.kinematics import RobotModel
from armsight.labeler.robots import registry_names, robot_spec, user_robot_spec
from armsight.labeler.transforms import make_transform, matrix_from_rotvec, matrix_from_rpy


def urdf_joint_positions(urdf, joint_names, q) -> np.ndarray:
    """Walk the URDF tree from its root: T_parent_child = origin(xyz, rpy) @ rotation(axis, q)."""
    root = ET.parse(urdf).getroot()
    joints = {j.find("child").get("link"): j for j in root.findall("joint")}
    values = dict(zip(joint_names, q))

    def T_base_link(link):
        if link not in joints:
            return np.eye(4), {}
        j = joints[link]
        T_parent, found = T_base_link(j.find("parent").get("link"))
        origin = j.find("origin")
        xyz = [float(v) for v in origin.get("xyz", "0 0 0").split()] if origin is not None else [0, 0, 0]
        rpy = [float(v) for v in origin.get("rpy", "0 0 0").split()] if origin is not None else [0, 0, 0]
        T_joint = T_parent @ make_transform(matrix_from_rpy(rpy), xyz)
        found = dict(found)
        found[j.get("name")] = T_joint[:3, 3].copy()
        if j.get("name") in values:
            axis = np.array([float(v) for v in j.find("axis").get("xyz").split()])
            T_joint = T_joint @ make_transform(matrix_from_rotvec(axis * values[j.get("name")]), [0, 0, 0])
        return T_joint, found

    last_child = [c for c, j in joints.items() if j.get("name") == joint_names[-1]][0]
    _, found = T_base_link(last_child)
    return np.array([found[n] for n in joint_names])


CONFIGS = {
    "ur5": [np.zeros(6), np.array([0.5, -1.2, 1.4, -0.3, 1.57, 2.0]), np.array([-2.0, -0.4, -1.0, 2.2, -0.7, 0.1])],
    "iiwa": [np.zeros(7), np.array([0.3, 0.8, -0.5, -1.4, 0.6, 1.1, -2.0]),
             np.array([-1.5, -1.2, 2.0, 1.0, -2.5, -0.4, 0.9])],
}


@pytest.mark.parametrize("name", ["ur5", "iiwa"])
def test_fk_matches_urdf_chain(name):
    model = RobotModel(robot_spec(name))
    for q in CONFIGS[name]:
        fk = model.fk(q)
        expected = urdf_joint_positions(model.spec.urdf, model.spec.joints, q)
        np.testing.assert_allclose(fk.joints_base_m, expected, atol=1e-3)


def test_ur5_zero_configuration_by_hand():
    """UR5 datasheet geometry: d1 0.089159, shoulder offset 0.13585, a2 0.425, a3 0.39225, elbow offset
    -0.1197, d5 0.09465 (from ur5_robot.urdf's joint origins)."""
    fk = RobotModel(robot_spec("ur5")).fk(np.zeros(6))
    d1, so, a2, a3, eo, d5 = 0.089159, 0.13585, 0.425, 0.39225, -0.1197, 0.09465
    expected = [[0, 0, d1], [0, so, d1], [a2, so + eo, d1], [a2 + a3, so + eo, d1],
                [a2 + a3, so + eo + 0.093, d1], [a2 + a3, so + eo + 0.093, d1 - d5]]
    np.testing.assert_allclose(fk.joints_base_m, expected, atol=1e-3)


def test_iiwa_zero_configuration_is_vertical():
    """At zero the iiwa 14 stands straight: joints on the z axis at the URDF's link offsets."""
    fk = RobotModel(robot_spec("iiwa")).fk(np.zeros(7))
    np.testing.assert_allclose(fk.joints_base_m[:, :2], 0, atol=1e-6)
    np.testing.assert_allclose(fk.joints_base_m[:, 2], [0.1575, 0.36, 0.5645, 0.78, 0.9645, 1.18, 1.261], atol=1e-3)


def test_registry_entries_and_frames():
    assert registry_names() == ["ur3", "ur5", "ur10", "panda", "iiwa"]
    for name, dof, flange in [("ur3", 6, "tool0"), ("ur10", 6, "tool0"), ("panda", 7, "panda_link8"),
                              ("iiwa", 7, "lbr_iiwa_link_7")]:
        spec = robot_spec(name)
        model = RobotModel(spec)
        assert model.dof == dof and spec.flange_frame == flange
        fk = model.fk(np.zeros(dof))
        assert (fk.T_base_geometries.shape[1:] == (4, 4)
                and len(fk.T_base_geometries) == len(model.visual.geometryObjects))
    assert robot_spec("ur5").base_frame == "world" and robot_spec("iiwa").base_frame == "lbr_iiwa_link_0"


def test_unknown_robot_lists_valid_names():
    with pytest.raises(ValueError, match="unknown robot 'ur7'; valid: ur3, ur5, ur10, panda, iiwa"):
        robot_spec("ur7")


def test_user_urdf_gives_same_fk_as_registry():
    spec = robot_spec("iiwa")
    user = user_robot_spec(spec.urdf, list(spec.package_dirs), "lbr_iiwa_link_7", "my_iiwa")
    assert user.joints == spec.joints
    q = CONFIGS["iiwa"][1]
    np.testing.assert_allclose(RobotModel(user).fk(q).joints_base_m, RobotModel(spec).fk(q).joints_base_m)


def test_fk_rejects_wrong_joint_count():
    with pytest.raises(ValueError, match="ur5 has 6 joints, got 7"):
        RobotModel(robot_spec("ur5")).fk(np.zeros(7))


@pytest.mark.parametrize("name", ["ur5", "iiwa"])
def test_flange_jacobian_matches_finite_differences_of_fk(name):
    """calibrate's analytic flange Jacobian (Pinocchio, LOCAL frame, rows reordered to [rot, trans]) against
    central differences of FK in the same body-frame convention: T(q + dq) ~ T(q) @ Exp(J dq)."""
    from armsight.labeler.calibration.calibrate import flange_jacobian
    from armsight.labeler.transforms import invert, rotvec_from_matrix

    model = RobotModel(robot_spec(name))
    rng = np.random.default_rng(7)
    h = 1e-5
    for _ in range(4):
        q = rng.uniform(model.lower_limits, model.upper_limits)
        T0_inv = invert(model.fk(q).T_base_flange)

        def body_log(dq):
            dT = T0_inv @ model.fk(q + dq).T_base_flange
            return np.concatenate([rotvec_from_matrix(dT[:3, :3]), dT[:3, 3]])

        fd = np.column_stack([(body_log(h * e) - body_log(-h * e)) / (2 * h) for e in np.eye(model.dof)])
        J = flange_jacobian(model, q)
        assert J.shape == (6, model.dof)
        np.testing.assert_allclose(J, fd, rtol=0, atol=1e-6)


def test_inverse_kinematics_reaches_a_reachable_pose_and_refuses_an_unreachable_one():
    from armsight.labeler.kinematics import solve_ik

    model = RobotModel(robot_spec("ur5"))
    rng = np.random.default_rng(5)
    reached = 0
    for _ in range(6):
        goal = model.flange_pose(rng.uniform(-np.pi, np.pi, model.dof))
        q = next((q for q in (solve_ik(model, goal, rng.uniform(-np.pi, np.pi, model.dof)) for _ in range(8))
                  if q is not None), None)
        if q is not None:
            reached += 1
            np.testing.assert_allclose(model.flange_pose(q), goal, atol=1e-8)
            assert model.within_limits(q).all()
    assert reached >= 5
    far = make_transform(np.eye(3), [2.5, 0.0, 0.5])                 # beyond the UR5's reach
    assert solve_ik(model, far, np.zeros(model.dof)) is None
