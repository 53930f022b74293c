"""Robot meshes from a Pinocchio geometry model, as trimesh objects in each geometry's own frame."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

from .errors import InputError


def load_mesh_parts(path: str | Path, scale: np.ndarray) -> list[trimesh.Trimesh]:
    """The parts of one mesh file (COLLADA scenes keep their per-part materials), scaled, in the file's frame."""
    try:
        loaded = trimesh.load(str(path), force="scene")
    except Exception as exc:  # trimesh raises many types for bad files
        raise InputError(f"cannot load mesh: {exc}", path=path) from None
    parts = []
    for node in loaded.graph.nodes_geometry:
        T, geom_name = loaded.graph[node]
        geom = loaded.geometry[geom_name]
        if not isinstance(geom, trimesh.Trimesh) or len(geom.faces) == 0:
            continue
        part = geom.copy()
        part.apply_transform(T)
        if not np.allclose(scale, 1.0):
            part.apply_transform(np.diag([*scale, 1.0]))
        parts.append(part)
    if not parts:
        raise InputError("mesh has no triangles", path=path)
    return parts


def _recolored(parts: list[trimesh.Trimesh], rgb) -> list[trimesh.Trimesh]:
    color = np.array([*(np.asarray(rgb) * 255).round(), 255], dtype=np.uint8)
    out = []
    for p in parts:
        p = trimesh.Trimesh(p.vertices, p.faces, process=False)
        p.visual = trimesh.visual.ColorVisuals(p, face_colors=np.tile(color, (len(p.faces), 1)))
        out.append(p)
    return out


def geometry_meshes(geom_model, colors: tuple[tuple[str, tuple], ...] = ()) -> list[list[trimesh.Trimesh]]:
    """For each geometry object of a Pinocchio GeometryModel: its mesh parts in the geometry frame.

    Primitive shapes (boxes, cylinders, spheres) become trimesh primitives of the same size. ``colors``
    ((geometry-name prefix, RGB 0..1), ...) paints matching geometries (a RobotSpec's ``mesh_colors``).
    """
    import coal

    out = []
    for g in geom_model.geometryObjects:
        paint = next((rgb for prefix, rgb in colors if g.name.startswith(prefix + "_") or g.name == prefix), None)
        if g.meshPath and Path(g.meshPath).suffix:
            parts = load_mesh_parts(g.meshPath, np.asarray(g.meshScale))
            out.append(_recolored(parts, paint) if paint is not None else parts)
            continue
        shape = g.geometry
        if isinstance(shape, coal.Box):
            prim = trimesh.creation.box(extents=2 * np.asarray(shape.halfSide))
        elif isinstance(shape, coal.Cylinder):
            prim = trimesh.creation.cylinder(radius=shape.radius, height=2 * shape.halfLength)
        elif isinstance(shape, coal.Sphere):
            prim = trimesh.creation.icosphere(radius=shape.radius)
        elif isinstance(shape, coal.Capsule):
            prim = trimesh.creation.capsule(radius=shape.radius, height=2 * shape.halfLength)
        else:
            raise InputError(f"geometry '{g.name}' has an unsupported shape {type(shape).__name__}")
        out.append([prim])
    return out


# what the corpus renderer's robot meshes are (keys the corpus stage: a corpus made with other meshes is stale)
SIMPLIFIED_MESHES = "welded, then quadric decimation to 0.2 of the triangles (since 2026-12-22)"


def welded(part: trimesh.Trimesh) -> trimesh.Trimesh:
    """``part`` with coincident vertices merged and degenerate or repeated faces dropped: one connected surface
    where the file has a triangle soup (COLLADA exports repeat a vertex per face, normals and UVs aside)."""
    out = trimesh.Trimesh(part.vertices, part.faces, process=False)
    out.merge_vertices(merge_tex=True, merge_norm=True)
    out.update_faces(out.nondegenerate_faces())
    out.update_faces(out.unique_faces())
    out.remove_unreferenced_vertices()
    return out


def simplified_parts(parts: list[trimesh.Trimesh], keep_fraction: float = 0.2,
                     min_triangles: int = 300) -> list[trimesh.Trimesh]:
    """A geometry's parts as one mesh with face colours (its materials baked in), welded (``welded``) and
    decimated by quadric error to about ``keep_fraction`` of the triangles (open3d): the corpus renderer's
    cheap robot meshes. Without the weld, decimating a triangle soup collapses single triangles and leaves
    holes (the Panda's meshes lost 35 % of their area, the corpus showed the room through the arm)."""
    import open3d as o3d

    out = []
    for part in parts:
        try:
            colours = part.visual.to_color().face_colors
        except (AttributeError, ValueError, TypeError):
            colours = getattr(part.visual, "face_colors", None)
        if colours is None or len(colours) != len(part.faces):
            colours = np.tile([180, 180, 180, 255], (len(part.faces), 1))
        colour = np.median(np.asarray(colours), axis=0).astype(np.uint8)  # parts carry one material each
        target = max(min_triangles, int(len(part.faces) * keep_fraction))
        part = welded(part)
        if target < len(part.faces):
            o3m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(part.vertices),
                                            o3d.utility.Vector3iVector(part.faces))
            o3m = o3m.simplify_quadric_decimation(target)
            part = trimesh.Trimesh(np.asarray(o3m.vertices), np.asarray(o3m.triangles), process=False)
        part.visual.face_colors = np.tile(colour, (len(part.faces), 1))
        out.append(part)
    return [trimesh.util.concatenate(out)]
