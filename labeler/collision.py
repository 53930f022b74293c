"""Self-collision of a robot from its URDF collision geometry (Pinocchio + coal).

Which link pairs to check follows what MoveIt's setup assistant does without an SRDF: every pair of
collision geometries, minus pairs on the same or adjacent joints, minus pairs already touching in the
neutral (all-zero, clipped to limits) configuration, minus pairs touching in nearly all random
configurations (meshes that overlap by construction). What remains can only touch when the arm folds onto
itself.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from .kinematics import RobotModel


class SelfCollision:
    """Self-collision checker for one RobotModel (its reduced model and collision geometry)."""

    def __init__(self, robot: RobotModel, samples: int = 120, seed: int = 0, always_fraction: float = 0.95):
        self.robot = robot
        model, geom = robot.model, robot.collision.copy()
        geom.addAllCollisionPairs()
        parents = [g.parentJoint for g in geom.geometryObjects]

        def adjacent(i: int, j: int) -> bool:
            a, b = parents[i], parents[j]
            return a == b or model.parents[a] == b or model.parents[b] == a

        for pair in list(geom.collisionPairs):
            if adjacent(pair.first, pair.second):
                geom.removeCollisionPair(pair)
        self.geom = geom
        self.gdata = pin.GeometryData(geom)
        lo, hi = robot.lower_limits, robot.upper_limits
        touching = self._touching(np.clip(np.zeros(robot.dof), lo, hi))
        rng = np.random.default_rng(seed)
        counts = np.zeros(len(geom.collisionPairs))
        for _ in range(samples):
            counts += self._touching(rng.uniform(np.maximum(lo, -np.pi), np.minimum(hi, np.pi)))
        drop = touching | (counts >= always_fraction * samples)
        for k in np.flatnonzero(drop)[::-1]:
            geom.removeCollisionPair(geom.collisionPairs[int(k)])
        self.gdata = pin.GeometryData(geom)
        self.pairs = [(geom.geometryObjects[p.first].name, geom.geometryObjects[p.second].name)
                      for p in geom.collisionPairs]

    def _touching(self, q: np.ndarray) -> np.ndarray:
        """Per checked pair: in contact at ``q``."""
        qf = self.robot.q_full(q)
        pin.computeCollisions(self.robot.model, self.robot.data, self.geom, self.gdata, qf, False)
        return np.array([r.isCollision() for r in self.gdata.collisionResults], dtype=bool)

    def collides(self, q: np.ndarray) -> bool:
        """Whether joint values ``q`` (registry order, rad) put two non-adjacent links in contact."""
        qf = self.robot.q_full(q)
        return bool(pin.computeCollisions(self.robot.model, self.robot.data, self.geom, self.gdata, qf, True))

    def colliding_pairs(self, q: np.ndarray) -> list[tuple[str, str]]:
        """Names of the geometry pairs in contact at ``q``."""
        return [p for p, hit in zip(self.pairs, self._touching(q)) if hit]
