"""A closed lab room around the robot and the camera, for corpus frames: floor, four walls and a ceiling
(so no view ends in a black void), posters on the walls, furniture and clutter (tables with tools, boxes,
shelves, cables), what the robot stands on, a key light that casts shadows plus ceiling lamps, and people.
``random_lab`` draws one (poses in the robot's base frame, z up, the base on z = 0)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import trimesh

from ..transforms import look_at, make_transform, matrix_from_rpy
from . import props
from .backgrounds import procedural_texture, random_texture
from .scene import Light, Plane


@dataclass
class PointLamp:
    position_base_m: np.ndarray
    color_rgb: tuple[float, float, float]
    intensity: float


@dataclass
class LabSpec:
    """One room: planes (floor, ceiling, walls, posters), clutter meshes (base frame), lights, people."""

    floor_z_m: float
    planes: list[Plane]
    clutter: list[trimesh.Trimesh]
    key_light: Light
    lamps: list[PointLamp]
    ambient: float
    people_xy: list[np.ndarray]            # per person: (frames, 2) positions on the floor
    people_look: list[tuple[float, tuple[int, int, int]]]   # per person: height (m), colour
    summary: dict = field(default_factory=dict)


def _wall_pose(centre: np.ndarray, inward: np.ndarray) -> np.ndarray:
    """A vertical plane at ``centre`` whose face (+z) looks along ``inward`` (horizontal)."""
    z = np.array([*inward, 0.0])
    x = np.cross([0, 0, 1.0], z)
    return make_transform(np.column_stack([x, np.cross(z, x), z]), centre)


def _colour_temperature(rng: np.random.Generator) -> tuple[float, float, float]:
    warm = rng.uniform(-1, 1)
    return tuple(float(c) for c in np.clip([1.0 + 0.12 * warm, 1.0, 1.0 - 0.25 * warm], 0.6, 1.0))


class _Floorplan:
    """Footprints taken so far (room frame, axis-aligned after rotation by each prop's yaw)."""

    def __init__(self, lo: np.ndarray, hi: np.ndarray, keep_out: list[tuple[np.ndarray, float]]):
        self.lo, self.hi = lo, hi
        self.keep_out = keep_out           # (centre xy, radius) discs nothing may overlap
        self.taken: list[tuple[np.ndarray, float]] = []

    def free(self, xy: np.ndarray, radius: float) -> bool:
        if np.any(xy - radius < self.lo) or np.any(xy + radius > self.hi):
            return False
        return all(np.linalg.norm(xy - c) > radius + r for c, r in self.keep_out + self.taken)

    def take(self, xy: np.ndarray, radius: float) -> None:
        self.taken.append((xy, radius))


def _placed(prop: props.Prop, T: np.ndarray) -> list[trimesh.Trimesh]:
    out = []
    for m in prop.meshes:
        m = m.copy()
        m.apply_transform(T)
        out.append(m)
    return out


def random_lab(rng: np.random.Generator, reach_m: float, T_base_camera: np.ndarray, floor_z_m: float,
               frames: int, clutter: tuple[int, int] = (8, 16), people_probability: float = 0.4,
               keep_out: list[tuple[np.ndarray, float]] = (), front_probability: float = 0.5) -> LabSpec:
    """A room enclosing the robot (base at the origin, standing ``-floor_z_m`` above the floor) and the
    camera, with clutter outside the arm's reach and away from the lens (with ``front_probability`` one or
    two props stand between the camera and the robot, and half the people walk there); ``keep_out`` adds
    discs (base frame xy, radius) to leave free (e.g. a second robot)."""
    yaw = rng.uniform(-np.pi, np.pi)
    R_room = matrix_from_rpy([0.0, 0.0, yaw])          # room frame -> base frame (rotation about z)
    cam_room = R_room.T @ T_base_camera[:3, 3]
    discs = [(np.zeros(2), reach_m + 0.3), (cam_room[:2], 0.5)]
    discs += [(R_room[:2, :2].T @ np.asarray(c), r + 0.2) for c, r in keep_out]
    pts = np.array([c + np.asarray(d, float) * r for c, r in discs for d in ([1, 0], [-1, 0], [0, 1], [0, -1])])
    lo = pts.min(0) - rng.uniform(0.2, 2.5, 2)
    hi = pts.max(0) + rng.uniform(0.2, 2.5, 2)
    height = max(rng.uniform(2.6, 4.0), cam_room[2] - floor_z_m + 0.4)
    ceiling_z = floor_z_m + height
    centre = (lo + hi) / 2
    size = hi - lo

    def to_base(T_room: np.ndarray) -> np.ndarray:
        return make_transform(R_room, np.zeros(3)) @ T_room

    planes = []
    name, tex = random_texture(rng, image_probability=0.15)
    over = 0.1   # planes overlap at the room's edges, so no crack opens between them
    planes.append(Plane(to_base(make_transform(np.eye(3), [*centre, floor_z_m - 0.001])), tuple(size + over), tex, name,
                        float(rng.uniform(0.4, 2.0))))
    ceil_kind = "tiles" if rng.random() < 0.6 else "concrete"
    tex = procedural_texture(ceil_kind, rng)
    tex = np.clip(tex.astype(np.float32) * 0.5 + 120, 0, 255).astype(np.uint8)  # ceilings are light
    planes.append(Plane(to_base(make_transform(matrix_from_rpy([np.pi, 0, 0]), [*centre, ceiling_z])), tuple(size + over),
                        tex, f"procedural:{ceil_kind}", float(rng.uniform(0.6, 1.5))))
    walls = [(np.array([1.0, 0]), lo[0], size[1]), (np.array([-1.0, 0]), hi[0], size[1]),
             (np.array([0, 1.0]), lo[1], size[0]), (np.array([0, -1.0]), hi[1], size[0])]
    wall_names = []
    for inward, at, length in walls:
        c = np.array([*centre, floor_z_m + height / 2])
        axis = 0 if inward[0] != 0 else 1
        c[axis] = at
        name, tex = random_texture(rng, image_probability=0.35)
        wall_names.append(name)
        tile = rng.uniform(2.0, 4.0) if name.startswith("image:") else rng.uniform(0.8, 3.0)
        planes.append(Plane(to_base(_wall_pose(c, inward)), (float(length + over), float(height + over)), tex, name,
                            float(tile)))
        for _ in range(int(rng.integers(0, 3))):   # posters, whiteboards, windows
            w, h = rng.uniform(0.4, 1.6), rng.uniform(0.3, 1.2)
            along = rng.uniform(-length / 2 + w / 2 + 0.1, length / 2 - w / 2 - 0.1) if length > w + 0.3 else 0.0
            pc = c.copy()
            pc[1 - axis] += along
            pc[2] = floor_z_m + rng.uniform(1.0, min(2.2, height - 0.3))
            pc[:2] += inward * 0.01
            pname, ptex = random_texture(rng, image_probability=0.6, size=256)
            planes.append(Plane(to_base(_wall_pose(pc, inward)), (float(w), float(h)), ptex, pname, float(max(w, h))))

    # clutter, in the room frame; the robot's reach and the camera stay clear
    keep = [(np.zeros(2), reach_m + 0.12), (cam_room[:2], 0.6)]
    keep += [(R_room[:2, :2].T @ c, r) for c, r in keep_out]
    plan = _Floorplan(lo + 0.02, hi - 0.02, keep)
    meshes: list[trimesh.Trimesh] = []
    kinds: list[str] = []
    if floor_z_m < -0.05:
        ped = props.pedestal(rng, -floor_z_m, reach_m)
        off = rng.uniform(-1, 1, 2) * np.maximum(np.array(ped.half_extents_m) - 0.15, 0)
        meshes += _placed(ped, make_transform(matrix_from_rpy([0, 0, rng.uniform(-np.pi, np.pi)]),
                                              [*off, floor_z_m]))
        kinds.append(ped.kind)
    n = int(rng.integers(clutter[0], clutter[1] + 1))
    cam_dist = float(np.linalg.norm(cam_room[:2]))
    to_cam = cam_room[:2] / max(cam_dist, 1e-6)
    front_left = int(rng.random() < front_probability) + int(rng.random() < front_probability / 2)
    for _ in range(n):
        kind = rng.choice(["table", "box", "shelf", "box", "table"])
        prop = {"table": props.table, "box": props.box, "shelf": props.shelf}[kind](rng)
        radius = float(np.hypot(*prop.half_extents_m))
        for _try in range(25):
            if kind == "shelf":   # against a wall, facing in
                inward, at, length = walls[int(rng.integers(4))]
                axis = 0 if inward[0] != 0 else 1
                xy = centre.copy()
                xy[axis] = at + inward[axis] * (prop.half_extents_m[1] + 0.03)
                xy[1 - axis] += rng.uniform(-0.5, 0.5) * max(length - 2 * prop.half_extents_m[0], 0)
                prop_yaw = float(np.arctan2(inward[1], inward[0]) - np.pi / 2)
                fit = radius * 0.6
            elif _try < 8 and front_left > 0:   # between the camera and the robot: hides part of it
                t = rng.uniform(0.0, 1.0)
                along = reach_m + 0.15 + radius + t * max(cam_dist - reach_m - 0.75 - 2 * radius, 0.0)
                side = np.array([-to_cam[1], to_cam[0]]) * rng.normal(0, 0.3)
                xy = to_cam * along + side
                prop_yaw = rng.uniform(-np.pi, np.pi)
                fit = radius
            elif rng.random() < 0.65:   # most clutter near the robot, where the camera looks
                angle = rng.uniform(-np.pi, np.pi)
                xy = np.array([np.cos(angle), np.sin(angle)]) * (reach_m + 0.15 + radius + rng.uniform(0, 1.5))
                prop_yaw = rng.uniform(-np.pi, np.pi)
                fit = radius
            else:
                xy = rng.uniform(lo + radius, hi - radius) if np.all(hi - lo > 2 * radius) else centre
                prop_yaw = rng.uniform(-np.pi, np.pi)
                fit = radius
            if plan.free(xy, fit):
                break
        else:
            continue
        plan.take(xy, fit)
        in_front = _try < 8 and front_left > 0 and kind != "shelf"
        front_left -= int(in_front)
        T = make_transform(matrix_from_rpy([0, 0, prop_yaw]), [*xy, floor_z_m])
        meshes += _placed(prop, T)
        kinds.append(f"{kind} (in front)" if in_front else kind)
        if kind == "table":   # things on the table
            for _k in range(int(rng.integers(1, 5))):
                item = props.tool(rng) if rng.random() < 0.7 else props.box(rng)
                hx, hy = prop.half_extents_m
                ix, iy = item.half_extents_m
                if ix >= hx or iy >= hy:
                    continue
                local = make_transform(matrix_from_rpy([0, 0, rng.uniform(-np.pi, np.pi) * 0.2]),
                                       [rng.uniform(-hx + ix, hx - ix), rng.uniform(-hy + iy, hy - iy), prop.top_m])
                meshes += _placed(item, T @ local)
                kinds.append(item.kind)
    for _ in range(int(rng.integers(1, 4))):   # cables on the floor, one often from the robot's stand
        start = rng.uniform(lo, hi) if rng.random() < 0.5 else rng.normal(0, 0.1, 2)
        end = rng.uniform(lo, hi)
        cab = props.floor_cable(rng, start, end, floor_z_m)
        meshes += _placed(cab, np.eye(4))
        kinds.append("cable")
    to_base_T = make_transform(R_room, np.zeros(3))
    for m in meshes:
        m.apply_transform(to_base_T)

    # light: a key light from above that casts the shadows, ceiling lamps, ambient
    az, el = rng.uniform(-np.pi, np.pi), np.deg2rad(rng.uniform(35, 85))
    src = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)]) * 5.0
    key = Light(look_at(src, np.zeros(3) + rng.normal(0, 0.05, 3)), _colour_temperature(rng),
                float(rng.uniform(1.5, 4.5)))
    lamps = []
    for _ in range(int(rng.integers(0, 3))):
        p_room = np.array([*rng.uniform(lo + 0.3, hi - 0.3), ceiling_z - 0.05])
        lamps.append(PointLamp(R_room @ p_room, _colour_temperature(rng), float(rng.uniform(2.0, 12.0))))
    ambient = float(rng.uniform(0.08, 0.35))

    people_xy, looks = [], []
    for _ in range(2):
        if rng.random() >= people_probability:
            continue
        track = []
        in_front = rng.random() < 0.6 and cam_dist > reach_m + 0.35 + 0.55
        for _f in range(frames):
            for _try in range(30):
                if in_front:   # somewhere on the way between the camera and the robot
                    along = rng.uniform(reach_m + 0.35, cam_dist - 0.55)
                    xy = to_cam * along + np.array([-to_cam[1], to_cam[0]]) * rng.normal(0, 0.25)
                else:
                    xy = rng.uniform(lo + 0.25, hi - 0.25)
                if np.linalg.norm(xy) > reach_m + 0.35 and np.linalg.norm(xy - cam_room[:2]) > 0.55:
                    break
            track.append(R_room[:2, :2] @ xy)
        people_xy.append(np.array(track))
        looks.append((float(rng.uniform(1.55, 1.9)), tuple(int(c) for c in rng.integers(25, 230, 3))))
    summary = {"room_size_m": [float(size[0]), float(size[1]), float(height)], "floor_z_m": float(floor_z_m),
               "walls": wall_names, "clutter": kinds, "lamps": len(lamps), "ambient": ambient,
               "key_light_elevation_deg": float(np.degrees(el)), "people": len(people_xy)}
    return LabSpec(floor_z_m, planes, meshes, key, lamps, ambient, people_xy, looks, summary)
