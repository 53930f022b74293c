"""Lab furniture and clutter as coloured trimesh meshes: tables, pedestals, boxes, shelves, cables, tools,
mugs. Each builder returns meshes in the prop's own frame (z up, standing on z = 0, centred on x = y = 0)
with face colours, and its footprint half-extents (m) so a room can place props without overlaps."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

WOOD = ((150, 110, 70), (205, 170, 120))
GREY = ((70, 70, 75), (200, 200, 205))
CARDBOARD = ((150, 110, 65), (200, 160, 110))


@dataclass
class Prop:
    """Meshes in the prop's frame, its footprint half-extents (x, y) and the height of its top (m)."""

    kind: str
    meshes: list[trimesh.Trimesh]
    half_extents_m: tuple[float, float]
    top_m: float


def _colour(rng: np.random.Generator, palette=None) -> np.ndarray:
    if palette is None:
        c = rng.integers(15, 240, 3)
    else:
        lo, hi = (np.array(p) for p in palette)
        c = lo + rng.random() * (hi - lo) + rng.normal(0, 8, 3)
    return np.array([*np.clip(c, 0, 255).astype(np.uint8), 255], np.uint8)


def _painted(mesh: trimesh.Trimesh, colour: np.ndarray) -> trimesh.Trimesh:
    mesh.visual.face_colors = np.tile(colour, (len(mesh.faces), 1))
    return mesh


def _box(extents, centre, colour) -> trimesh.Trimesh:
    b = trimesh.creation.box(extents=np.asarray(extents, float))
    b.apply_translation(centre)
    return _painted(b, colour)


def table(rng: np.random.Generator) -> Prop:
    """A lab table or workbench: a top on four legs (sometimes a lower shelf)."""
    w, d = rng.uniform(0.8, 2.0), rng.uniform(0.5, 1.0)
    h, t = rng.uniform(0.7, 0.95), rng.uniform(0.025, 0.05)
    top_c = _colour(rng, WOOD if rng.random() < 0.5 else GREY)
    leg_c = _colour(rng, GREY)
    leg = rng.uniform(0.03, 0.06)
    parts = [_box((w, d, t), (0, 0, h - t / 2), top_c)]
    for sx in (-1, 1):
        for sy in (-1, 1):
            parts.append(_box((leg, leg, h - t), (sx * (w / 2 - leg), sy * (d / 2 - leg), (h - t) / 2), leg_c))
    if rng.random() < 0.4:
        parts.append(_box((w - 2 * leg, d - 2 * leg, 0.02), (0, 0, rng.uniform(0.15, 0.3)), top_c))
    return Prop("table", parts, (w / 2, d / 2), h)


def pedestal(rng: np.random.Generator, height_m: float, reach_m: float) -> Prop:
    """What the robot stands on: a steel stand or a table top wide enough for its base (top at height_m)."""
    side = rng.uniform(0.35, 0.6) if rng.random() < 0.5 else rng.uniform(0.7, 1.4) * max(reach_m, 0.6)
    depth = side * rng.uniform(0.6, 1.0)
    c = _colour(rng, GREY if rng.random() < 0.7 else WOOD)
    if side < 0.65:  # a solid stand
        return Prop("pedestal", [_box((side, depth, height_m), (0, 0, height_m / 2), c)], (side / 2, depth / 2),
                    height_m)
    t = 0.04
    leg = 0.06
    parts = [_box((side, depth, t), (0, 0, height_m - t / 2), c)]
    leg_c = _colour(rng, GREY)
    for sx in (-1, 1):
        for sy in (-1, 1):
            parts.append(_box((leg, leg, height_m - t), (sx * (side / 2 - leg), sy * (depth / 2 - leg),
                                                         (height_m - t) / 2), leg_c))
    return Prop("pedestal", parts, (side / 2, depth / 2), height_m)


def box(rng: np.random.Generator) -> Prop:
    """A cardboard box, crate or case, sometimes a small stack."""
    palette = CARDBOARD if rng.random() < 0.6 else None
    e = rng.uniform([0.15, 0.15, 0.1], [0.7, 0.6, 0.6])
    parts = [_box(e, (0, 0, e[2] / 2), _colour(rng, palette))]
    top = e[2]
    if rng.random() < 0.4:
        e2 = e * rng.uniform(0.5, 0.95, 3)
        parts.append(_box(e2, (rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05), top + e2[2] / 2),
                          _colour(rng, palette)))
        top += e2[2]
    return Prop("box", parts, (e[0] / 2, e[1] / 2), top)


def shelf(rng: np.random.Generator) -> Prop:
    """An open shelf unit with boards and a few things on them."""
    w, d, h = rng.uniform(0.8, 1.8), rng.uniform(0.3, 0.5), rng.uniform(1.2, 2.2)
    frame_c, board_c = _colour(rng, GREY), _colour(rng, WOOD if rng.random() < 0.5 else GREY)
    post = 0.04
    parts = []
    for sx in (-1, 1):
        for sy in (-1, 1):
            parts.append(_box((post, post, h), (sx * (w / 2 - post / 2), sy * (d / 2 - post / 2), h / 2), frame_c))
    levels = int(rng.integers(3, 6))
    for z in np.linspace(0.1, h - 0.02, levels):
        parts.append(_box((w, d, 0.02), (0, 0, z), board_c))
        x = -w / 2 + 0.05
        while x < w / 2 - 0.15 and z < h - 0.1:
            e = rng.uniform([0.08, 0.1, 0.08], [0.35, d - 0.05, 0.3])
            if x + e[0] > w / 2 - 0.03:
                break
            if rng.random() < 0.7:
                parts.append(_box(e, (x + e[0] / 2, 0, z + 0.01 + e[2] / 2), _colour(rng)))
            x += e[0] + rng.uniform(0.02, 0.15)
    return Prop("shelf", parts, (w / 2, d / 2), h)


def cable(rng: np.random.Generator, points_m: np.ndarray, radius_m: float | None = None) -> Prop:
    """A cable or hose along a polyline (in the prop's frame), as a chain of thin cylinders."""
    r = radius_m or rng.uniform(0.006, 0.02)
    c = _colour(rng, ((10, 10, 10), (60, 60, 70)) if rng.random() < 0.6 else None)
    parts = []
    for a, b in zip(points_m[:-1], points_m[1:]):
        if np.linalg.norm(b - a) < 1e-4:
            continue
        parts.append(_painted(trimesh.creation.cylinder(radius=r, segment=np.stack([a, b]), sections=6), c))
        parts.append(_painted(trimesh.creation.icosphere(subdivisions=0, radius=r), c))
        parts[-1].apply_translation(b)
    lo, hi = points_m.min(0), points_m.max(0)
    return Prop("cable", parts, tuple(np.maximum((hi - lo)[:2] / 2, r)), float(hi[2] + r))


def floor_cable(rng: np.random.Generator, start_xy: np.ndarray, end_xy: np.ndarray, z_m: float) -> Prop:
    """A cable lying on a surface at height ``z_m`` from ``start_xy`` to ``end_xy``, wiggling."""
    n = int(rng.integers(8, 16))
    s = np.linspace(0, 1, n)[:, None]
    line = start_xy * (1 - s) + end_xy * s
    normal = np.array([-(end_xy - start_xy)[1], (end_xy - start_xy)[0]])
    normal /= max(np.linalg.norm(normal), 1e-6)
    wiggle = np.cumsum(rng.normal(0, 0.04, n)) * np.sin(np.pi * s[:, 0])
    xy = line + normal * wiggle[:, None]
    r = rng.uniform(0.006, 0.015)
    return cable(rng, np.column_stack([xy, np.full(n, z_m + r)]), r)


def tool(rng: np.random.Generator) -> Prop:
    """A small thing on a table: screwdriver, wrench, hammer, mug, can, tape roll or a small case."""
    kind = rng.choice(["screwdriver", "wrench", "hammer", "mug", "can", "tape", "case"])
    c = _colour(rng)
    if kind == "screwdriver":
        length = rng.uniform(0.15, 0.25)
        handle = _painted(trimesh.creation.cylinder(radius=0.014, height=length * 0.45, sections=10), c)
        handle.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0]))
        handle.apply_translation([-length * 0.25, 0, 0.014])
        shaft = _painted(trimesh.creation.cylinder(radius=0.003, height=length * 0.55, sections=6),
                         _colour(rng, GREY))
        shaft.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0]))
        shaft.apply_translation([length * 0.25, 0, 0.014])
        parts, half, top = [handle, shaft], (length / 2, 0.015), 0.028
    elif kind == "wrench":
        length = rng.uniform(0.15, 0.3)
        parts = [_box((length, 0.025, 0.006), (0, 0, 0.003), _colour(rng, GREY)),
                 _box((0.04, 0.045, 0.008), (length / 2, 0, 0.004), _colour(rng, GREY))]
        half, top = (length / 2 + 0.02, 0.025), 0.008
    elif kind == "hammer":
        length = rng.uniform(0.25, 0.35)
        handle = _painted(trimesh.creation.cylinder(radius=0.013, height=length, sections=10), c)
        handle.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0]))
        handle.apply_translation([0, 0, 0.013])
        parts = [handle, _box((0.03, 0.1, 0.03), (length / 2, 0, 0.015), _colour(rng, GREY))]
        half, top = (length / 2 + 0.02, 0.05), 0.03
    elif kind in ("mug", "can"):
        r, h = (0.04, 0.1) if kind == "mug" else (0.033, 0.12)
        body = _painted(trimesh.creation.cylinder(radius=r, height=h, sections=16), c)
        body.apply_translation([0, 0, h / 2])
        parts, half, top = [body], (r, r), h
    elif kind == "tape":
        roll = _painted(trimesh.creation.annulus(r_min=0.025, r_max=0.05, height=0.05, sections=16), c)
        roll.apply_translation([0, 0, 0.025])
        parts, half, top = [roll], (0.05, 0.05), 0.05
    else:
        e = rng.uniform([0.15, 0.1, 0.05], [0.45, 0.3, 0.15])
        parts, half, top = [_box(e, (0, 0, e[2] / 2), c)], (e[0] / 2, e[1] / 2), e[2]
    return Prop(str(kind), parts, half, top)
