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


@dataclass
class _Room:
    """A room's box in its own frame (a yaw about the base's z axis): x/y bounds, heights, the camera."""

    R_room: np.ndarray          # room frame -> base frame
    lo: np.ndarray
    hi: np.ndarray
    floor_z_m: float
    height_m: float
    camera_xy: np.ndarray       # in the room frame

    @property
    def centre(self) -> np.ndarray:
        return (self.lo + self.hi) / 2

    @property
    def size(self) -> np.ndarray:
        return self.hi - self.lo

    @property
    def ceiling_z_m(self) -> float:
        return self.floor_z_m + self.height_m

    @property
    def walls(self) -> list[tuple[np.ndarray, float, float]]:
        """(inward normal, position along it, length) of the four walls."""
        lo, hi, size = self.lo, self.hi, self.size
        return [(np.array([1.0, 0]), lo[0], size[1]), (np.array([-1.0, 0]), hi[0], size[1]),
                (np.array([0, 1.0]), lo[1], size[0]), (np.array([0, -1.0]), hi[1], size[0])]

    def to_base(self, T_room: np.ndarray) -> np.ndarray:
        return make_transform(self.R_room, np.zeros(3)) @ T_room


def _room_box(rng: np.random.Generator, reach_m: float, T_base_camera: np.ndarray, floor_z_m: float,
              keep_out) -> _Room:
    """A random yaw and a box around the arm's reach, the camera and the ``keep_out`` discs, with margins."""
    R_room = matrix_from_rpy([0.0, 0.0, rng.uniform(-np.pi, np.pi)])
    cam_room = R_room.T @ T_base_camera[:3, 3]
    discs = [(np.zeros(2), reach_m + 0.3), (cam_room[:2], 0.5)]
    discs += [(R_room[:2, :2].T @ np.asarray(c), r + 0.2) for c, r in keep_out]
    pts = np.array([c + np.asarray(d, float) * r for c, r in discs for d in ([1, 0], [-1, 0], [0, 1], [0, -1])])
    lo = pts.min(0) - rng.uniform(0.2, 2.5, 2)
    hi = pts.max(0) + rng.uniform(0.2, 2.5, 2)
    height = max(rng.uniform(2.6, 4.0), cam_room[2] - floor_z_m + 0.4)
    return _Room(R_room, lo, hi, floor_z_m, float(height), cam_room[:2])


def _room_planes(rng: np.random.Generator, room: _Room) -> tuple[list[Plane], list[str]]:
    """Floor, ceiling, four walls (overlapping at the edges, so no crack opens) and posters on the walls."""
    over = 0.1
    planes = []
    name, tex = random_texture(rng, image_probability=0.15)
    planes.append(Plane(room.to_base(make_transform(np.eye(3), [*room.centre, room.floor_z_m - 0.001])),
                        tuple(room.size + over), tex, name, float(rng.uniform(0.4, 2.0))))
    ceil_kind = "tiles" if rng.random() < 0.6 else "concrete"
    tex = procedural_texture(ceil_kind, rng)
    tex = np.clip(tex.astype(np.float32) * 0.5 + 120, 0, 255).astype(np.uint8)  # ceilings are light
    planes.append(Plane(room.to_base(make_transform(matrix_from_rpy([np.pi, 0, 0]), [*room.centre, room.ceiling_z_m])),
                        tuple(room.size + over), tex, f"procedural:{ceil_kind}", float(rng.uniform(0.6, 1.5))))
    wall_names = []
    for inward, at, length in room.walls:
        c = np.array([*room.centre, room.floor_z_m + room.height_m / 2])
        axis = 0 if inward[0] != 0 else 1
        c[axis] = at
        name, tex = random_texture(rng, image_probability=0.35)
        wall_names.append(name)
        tile = rng.uniform(2.0, 4.0) if name.startswith("image:") else rng.uniform(0.8, 3.0)
        planes.append(Plane(room.to_base(_wall_pose(c, inward)), (float(length + over), float(room.height_m + over)),
                            tex, name, float(tile)))
        for _ in range(int(rng.integers(0, 3))):   # posters, whiteboards, windows
            w, h = rng.uniform(0.4, 1.6), rng.uniform(0.3, 1.2)
            along = rng.uniform(-length / 2 + w / 2 + 0.1, length / 2 - w / 2 - 0.1) if length > w + 0.3 else 0.0
            pc = c.copy()
            pc[1 - axis] += along
            pc[2] = room.floor_z_m + rng.uniform(1.0, min(2.2, room.height_m - 0.3))
            pc[:2] += inward * 0.01
            pname, ptex = random_texture(rng, image_probability=0.6, size=256)
            planes.append(Plane(room.to_base(_wall_pose(pc, inward)), (float(w), float(h)), ptex, pname,
                                float(max(w, h))))
    return planes, wall_names


def _prop_spot(rng: np.random.Generator, kind: str, prop: props.Prop, room: _Room, plan: _Floorplan,
               reach_m: float, front: bool) -> tuple[np.ndarray, float, float, bool] | None:
    """Where a prop goes (room-frame xy, yaw, footprint radius, whether it stands in front of the robot):
    shelves against a wall; with ``front`` first tries between camera and robot; else mostly near the
    robot; None when no free spot is found."""
    radius = float(np.hypot(*prop.half_extents_m))
    cam_dist = float(np.linalg.norm(room.camera_xy))
    to_cam = room.camera_xy / max(cam_dist, 1e-6)
    lo, hi = room.lo, room.hi
    for attempt in range(25):
        if kind == "shelf":
            inward, at, length = room.walls[int(rng.integers(4))]
            axis = 0 if inward[0] != 0 else 1
            xy = room.centre.copy()
            xy[axis] = at + inward[axis] * (prop.half_extents_m[1] + 0.03)
            xy[1 - axis] += rng.uniform(-0.5, 0.5) * max(length - 2 * prop.half_extents_m[0], 0)
            yaw = float(np.arctan2(inward[1], inward[0]) - np.pi / 2)
            fit = radius * 0.6
        elif attempt < 8 and front:   # between the camera and the robot: hides part of it
            t = rng.uniform(0.0, 1.0)
            along = reach_m + 0.15 + radius + t * max(cam_dist - reach_m - 0.75 - 2 * radius, 0.0)
            xy = to_cam * along + np.array([-to_cam[1], to_cam[0]]) * rng.normal(0, 0.3)
            yaw, fit = rng.uniform(-np.pi, np.pi), radius
        elif rng.random() < 0.65:   # most clutter near the robot, where the camera looks
            angle = rng.uniform(-np.pi, np.pi)
            xy = np.array([np.cos(angle), np.sin(angle)]) * (reach_m + 0.15 + radius + rng.uniform(0, 1.5))
            yaw, fit = rng.uniform(-np.pi, np.pi), radius
        else:
            xy = rng.uniform(lo + radius, hi - radius) if np.all(hi - lo > 2 * radius) else room.centre
            yaw, fit = rng.uniform(-np.pi, np.pi), radius
        if plan.free(xy, fit):
            return xy, float(yaw), fit, attempt < 8 and front and kind != "shelf"
    return None


def _things_on(rng: np.random.Generator, table: props.Prop, T_room_table: np.ndarray) -> tuple[list, list[str]]:
    """1-4 tools or small boxes on a table's top."""
    meshes, kinds = [], []
    for _ in range(int(rng.integers(1, 5))):
        item = props.tool(rng) if rng.random() < 0.7 else props.box(rng)
        hx, hy = table.half_extents_m
        ix, iy = item.half_extents_m
        if ix >= hx or iy >= hy:
            continue
        local = make_transform(matrix_from_rpy([0, 0, rng.uniform(-np.pi, np.pi) * 0.2]),
                               [rng.uniform(-hx + ix, hx - ix), rng.uniform(-hy + iy, hy - iy), table.top_m])
        meshes += _placed(item, T_room_table @ local)
        kinds.append(item.kind)
    return meshes, kinds


def _clutter(rng: np.random.Generator, room: _Room, reach_m: float, count: tuple[int, int], keep_out,
             front_probability: float) -> tuple[list[trimesh.Trimesh], list[str]]:
    """The robot's stand (when it is raised), furniture with things on it, and cables; meshes in the base
    frame, and what they are."""
    keep = [(np.zeros(2), reach_m + 0.12), (room.camera_xy, 0.6)]
    keep += [(room.R_room[:2, :2].T @ c, r) for c, r in keep_out]
    plan = _Floorplan(room.lo + 0.02, room.hi - 0.02, keep)
    meshes: list[trimesh.Trimesh] = []
    kinds: list[str] = []
    floor_z = room.floor_z_m
    if floor_z < -0.05:
        ped = props.pedestal(rng, -floor_z, reach_m)
        off = rng.uniform(-1, 1, 2) * np.maximum(np.array(ped.half_extents_m) - 0.15, 0)
        meshes += _placed(ped, make_transform(matrix_from_rpy([0, 0, rng.uniform(-np.pi, np.pi)]), [*off, floor_z]))
        kinds.append(ped.kind)
    n = int(rng.integers(count[0], count[1] + 1))
    front_left = int(rng.random() < front_probability) + int(rng.random() < front_probability / 2)
    for _ in range(n):
        kind = str(rng.choice(["table", "box", "shelf", "box", "table"]))
        prop = {"table": props.table, "box": props.box, "shelf": props.shelf}[kind](rng)
        spot = _prop_spot(rng, kind, prop, room, plan, reach_m, front_left > 0)
        if spot is None:
            continue
        xy, yaw, fit, in_front = spot
        plan.take(xy, fit)
        front_left -= int(in_front)
        T = make_transform(matrix_from_rpy([0, 0, yaw]), [*xy, floor_z])
        meshes += _placed(prop, T)
        kinds.append(f"{kind} (in front)" if in_front else kind)
        if kind == "table":
            more, what = _things_on(rng, prop, T)
            meshes += more
            kinds += what
    for _ in range(int(rng.integers(1, 4))):   # cables on the floor, one often from the robot's stand
        start = rng.uniform(room.lo, room.hi) if rng.random() < 0.5 else rng.normal(0, 0.1, 2)
        end = rng.uniform(room.lo, room.hi)
        meshes += _placed(props.floor_cable(rng, start, end, floor_z), np.eye(4))
        kinds.append("cable")
    to_base = make_transform(room.R_room, np.zeros(3))
    for m in meshes:
        m.apply_transform(to_base)
    return meshes, kinds


def _lights(rng: np.random.Generator, room: _Room) -> tuple[Light, list[PointLamp], float, float]:
    """A key light from 35-85 deg elevation (it casts the shadows), 0-2 ceiling lamps, the ambient level;
    and the key light's elevation (rad)."""
    az, el = rng.uniform(-np.pi, np.pi), np.deg2rad(rng.uniform(35, 85))
    src = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)]) * 5.0
    key = Light(look_at(src, np.zeros(3) + rng.normal(0, 0.05, 3)), _colour_temperature(rng),
                float(rng.uniform(1.5, 4.5)))
    lamps = []
    for _ in range(int(rng.integers(0, 3))):
        p_room = np.array([*rng.uniform(room.lo + 0.3, room.hi - 0.3), room.ceiling_z_m - 0.05])
        lamps.append(PointLamp(room.R_room @ p_room, _colour_temperature(rng), float(rng.uniform(2.0, 12.0))))
    return key, lamps, float(rng.uniform(0.08, 0.35)), float(el)


def _people(rng: np.random.Generator, room: _Room, reach_m: float, frames: int, probability: float):
    """Up to two people, each with probability ``probability``: a floor position per frame (base frame xy),
    60 % of them between camera and robot where there is room; and their height and colour."""
    cam_dist = float(np.linalg.norm(room.camera_xy))
    to_cam = room.camera_xy / max(cam_dist, 1e-6)
    tracks, looks = [], []
    for _ in range(2):
        if rng.random() >= probability:
            continue
        track = []
        in_front = rng.random() < 0.6 and cam_dist > reach_m + 0.35 + 0.55
        for _f in range(frames):
            for _try in range(30):
                if in_front:   # somewhere on the way between the camera and the robot
                    along = rng.uniform(reach_m + 0.35, cam_dist - 0.55)
                    xy = to_cam * along + np.array([-to_cam[1], to_cam[0]]) * rng.normal(0, 0.25)
                else:
                    xy = rng.uniform(room.lo + 0.25, room.hi - 0.25)
                if np.linalg.norm(xy) > reach_m + 0.35 and np.linalg.norm(xy - room.camera_xy) > 0.55:
                    break
            track.append(room.R_room[:2, :2] @ xy)
        tracks.append(np.array(track))
        looks.append((float(rng.uniform(1.55, 1.9)), tuple(int(c) for c in rng.integers(25, 230, 3))))
    return tracks, looks


def random_lab(rng: np.random.Generator, reach_m: float, T_base_camera: np.ndarray, floor_z_m: float,
               frames: int, clutter: tuple[int, int] = (8, 16), people_probability: float = 0.4,
               keep_out: list[tuple[np.ndarray, float]] = (), front_probability: float = 0.5) -> LabSpec:
    """A room enclosing the robot (base at the origin, standing ``-floor_z_m`` above the floor) and the
    camera, with clutter outside the arm's reach and away from the lens (with ``front_probability`` one or
    two props stand between the camera and the robot, and most people walk there); ``keep_out`` adds
    discs (base frame xy, radius) to leave free (e.g. a second robot)."""
    room = _room_box(rng, reach_m, T_base_camera, floor_z_m, keep_out)
    planes, wall_names = _room_planes(rng, room)
    meshes, kinds = _clutter(rng, room, reach_m, clutter, keep_out, front_probability)
    key, lamps, ambient, elevation = _lights(rng, room)
    tracks, looks = _people(rng, room, reach_m, frames, people_probability)
    summary = {"room_size_m": [float(room.size[0]), float(room.size[1]), room.height_m], "floor_z_m": float(floor_z_m),
               "walls": wall_names, "clutter": kinds, "lamps": len(lamps), "ambient": ambient,
               "key_light_elevation_deg": float(np.degrees(elevation)), "people": len(tracks)}
    return LabSpec(floor_z_m, planes, meshes, key, lamps, ambient, tracks, looks, summary)
