"""Forward kinematics with Pinocchio: link/geometry poses and joint positions in the base frame.

``RobotModel`` wraps Pinocchio's fixed ``model`` and scratch ``data`` (created once, then reused);
joint positions are the origins of the actuated joints' frames, the base is the root link's origin.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from .errors import InputError
from .robots import RobotSpec


@dataclass(frozen=True)
class FkResult:
    """FK at one configuration, all in the base frame (m)."""

    joints_base_m: np.ndarray        # (n_joints, 3) origins of the actuated joints' frames
    T_base_flange: np.ndarray        # (4, 4)
    T_base_geometries: np.ndarray    # (n_geometries, 4, 4) placements of the chosen geometry set


class RobotModel:
    """A robot's Pinocchio model reduced to its actuated joints, with visual and collision geometry."""

    def __init__(self, spec: RobotSpec):
        self.spec = spec
        try:
            model, collision, visual = pin.buildModelsFromUrdf(str(spec.urdf), [str(d) for d in spec.package_dirs])
        except (ValueError, RuntimeError) as exc:
            raise InputError(f"Pinocchio cannot load the URDF: {exc}", path=spec.urdf) from None
        names = list(model.names)
        missing = [j for j in spec.joints if j not in names]
        if missing:
            raise InputError(f"joints {missing} are not in the URDF", path=spec.urdf)
        keep = set(spec.joints)
        lock_ids = [model.getJointId(n) for n in names[1:] if n not in keep]
        if lock_ids:
            q_lock = pin.neutral(model)
            for jname, value in spec.locked_joints.items():
                jid = model.getJointId(jname)
                q_lock[model.joints[jid].idx_q] = value
            model, (visual, collision) = pin.buildReducedModel(model, [visual, collision], lock_ids, q_lock)
        order = [model.getJointId(j) for j in spec.joints]
        if any(model.joints[jid].nq != 1 for jid in order):
            raise InputError("only single-DoF (revolute/prismatic) actuated joints are supported", path=spec.urdf)
        self.model = model
        self.visual = visual
        self.collision = collision
        self._joint_ids = order
        self._idx_q = np.array([model.joints[jid].idx_q for jid in order])
        self._idx_v = np.array([model.joints[jid].idx_v for jid in order])
        if not model.existFrame(spec.flange_frame):
            raise InputError(f"flange frame '{spec.flange_frame}' not in the model", path=spec.urdf)
        self._flange_id = model.getFrameId(spec.flange_frame)
        self.data = model.createData()
        self.visual_data = pin.GeometryData(visual)
        self.collision_data = pin.GeometryData(collision)

    @property
    def dof(self) -> int:
        return len(self._joint_ids)

    @property
    def lower_limits(self) -> np.ndarray:
        return self.model.lowerPositionLimit[self._idx_q].copy()

    @property
    def upper_limits(self) -> np.ndarray:
        return self.model.upperPositionLimit[self._idx_q].copy()

    def geometry_model(self, mesh_set: str) -> pin.GeometryModel:
        if mesh_set not in ("visual", "collision"):
            raise ValueError(f"mesh set must be 'visual' or 'collision', got '{mesh_set}'")
        return self.visual if mesh_set == "visual" else self.collision

    def q_full(self, q: np.ndarray) -> np.ndarray:
        """Pinocchio configuration vector from joint values in registry order."""
        q = np.asarray(q, dtype=float).reshape(-1)
        if q.shape[0] != self.dof:
            raise ValueError(f"{self.spec.name} has {self.dof} joints, got {q.shape[0]} values")
        qf = pin.neutral(self.model)
        qf[self._idx_q] = q
        return qf

    def fk(self, q: np.ndarray, mesh_set: str = "visual") -> FkResult:
        """Joint positions, flange pose and geometry placements (base frame) at joint values ``q`` (rad)."""
        qf = self.q_full(q)
        pin.forwardKinematics(self.model, self.data, qf)
        pin.updateFramePlacement(self.model, self.data, self._flange_id)
        geom = self.geometry_model(mesh_set)
        gdata = self.visual_data if mesh_set == "visual" else self.collision_data
        pin.updateGeometryPlacements(self.model, self.data, geom, gdata)
        joints = np.array([self.data.oMi[jid].translation for jid in self._joint_ids])
        T_geoms = np.array([g.homogeneous for g in gdata.oMg])
        return FkResult(joints, self.data.oMf[self._flange_id].homogeneous.copy(), T_geoms)

    def flange_pose(self, q: np.ndarray) -> np.ndarray:
        """``T_base_flange`` at joint values ``q`` (rad), without the geometry placements ``fk`` computes."""
        pin.forwardKinematics(self.model, self.data, self.q_full(q))
        pin.updateFramePlacement(self.model, self.data, self._flange_id)
        return self.data.oMf[self._flange_id].homogeneous.copy()

    def flange_jacobian(self, q: np.ndarray) -> np.ndarray:
        """(6, dof) Jacobian of the flange frame in Pinocchio's LOCAL frame: rows [v; omega] (linear then
        angular velocity, both in flange axes), columns in registry order, so that to first order
        ``T_base_flange(q + dq) = T_base_flange(q) @ Exp(J dq)`` (SE(3) exponential of the twist [v; omega])."""
        J = pin.computeFrameJacobian(self.model, self.data, self.q_full(q), self._flange_id,
                                     pin.ReferenceFrame.LOCAL)
        return J[:, self._idx_v]

    def joint_position_jacobians(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Joint origins (dof, 3) in the base frame and their derivatives d p / d q, (dof, 3, dof).

        Pinocchio's joint Jacobian in LOCAL_WORLD_ALIGNED is [v; omega] of the joint frame with the world's
        axes, so its first three rows are the derivative of the joint origin in the base frame."""
        pin.computeJointJacobians(self.model, self.data, self.q_full(q))
        idx_v = [self.model.joints[jid].idx_v for jid in self._joint_ids]
        points = np.array([self.data.oMi[jid].translation for jid in self._joint_ids])
        J = np.array([pin.getJointJacobian(self.model, self.data, jid,
                                           pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)[:3, idx_v]
                      for jid in self._joint_ids])
        return points, J

    def within_limits(self, q: np.ndarray, tol: float = 1e-6) -> np.ndarray:
        """Per joint: whether ``q`` lies within the URDF's position limits."""
        q = np.asarray(q, dtype=float)
        return (q >= self.lower_limits - tol) & (q <= self.upper_limits + tol)


def robot_reach_m(model: RobotModel) -> float:
    """Distance from the base to the farthest joint or flange at the zero configuration (m)."""
    fk = model.fk(np.clip(np.zeros(model.dof), model.lower_limits, model.upper_limits))
    pts = np.vstack([fk.joints_base_m, fk.T_base_flange[:3, 3]])
    return float(np.max(np.linalg.norm(pts, axis=1)))


def solve_ik(model: RobotModel, T_base_flange: np.ndarray, q0: np.ndarray, iterations: int = 100,
             tol: float = 1e-9, damping: float = 1e-4, max_step_rad: float = 0.5) -> np.ndarray | None:
    """Joint values (rad) that put the flange at ``T_base_flange``, by damped least squares from ``q0`` on the
    flange's body twist error, each step at most ``max_step_rad`` per joint; None unless it converges (twist
    error below ``tol``) within the joint limits."""
    goal = pin.SE3(np.asarray(T_base_flange, float))
    q = np.clip(np.asarray(q0, float), model.lower_limits, model.upper_limits)
    for _ in range(iterations):
        err = pin.log6(pin.SE3(model.flange_pose(q)).actInv(goal)).vector      # [v; omega], flange axes
        if np.linalg.norm(err) < tol:
            return q if np.all(model.within_limits(q)) else None
        J = model.flange_jacobian(q)
        step = J.T @ np.linalg.solve(J @ J.T + damping * np.eye(6), err)
        step *= min(1.0, max_step_rad / max(float(np.abs(step).max()), 1e-300))
        q = np.clip(q + step, model.lower_limits, model.upper_limits)
    return None
