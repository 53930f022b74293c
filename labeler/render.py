"""Offscreen rendering with pyrender: depth, masks and colour from an OpenCV camera.

Conventions converted here, once:
- pyrender's camera is OpenGL's (y up, looking down -z): its pose is ``T_camera_gl = diag(1, -1, -1, 1)``
  inside an OpenCV camera frame, which is this module's world frame.
- OpenCV puts pixel (u, v)'s centre at integer (u, v); OpenGL at (u + 0.5, v + 0.5), so the principal point
  is given to pyrender shifted by +0.5 px. Depth and masks are rendered with multisampling off (pyrender's
  SEG pass), because a multisampled depth buffer resolves to a sample that is not the pixel centre.
- Lens distortion: the scene is rendered through an undistorted (pinhole) virtual camera that covers every
  distorted pixel's ray, then resampled along each pixel's ray: colour bilinearly; depth bilinearly inside
  surfaces and nearest across depth edges (``_resample_depth``), the silhouette by bilinear coverage. Depth is
  z in the camera frame, which resampling along rays preserves.

Shading: pyrender's own metallic-roughness shader, or (``fast_shading=True``) armsight's
``labeler/shaders/fast_mesh.frag`` (Lambert plus normalised Blinn-Phong, one bilinear shadow lookup), which
costs about a third as much per fragment on llvmpipe; ``multisample=False`` drops pyrender's 4x MSAA colour
buffer. The corpus simulator uses both.

The OpenGL platform (``egl`` default, or ``osmesa``) is process-wide: it is fixed by ``PYOPENGL_PLATFORM``
or by the first ``Renderer(backend=...)`` in the process.
"""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass

import cv2
import numpy as np

from .camera import CameraIntrinsics, undistorted_rays
from .errors import InputError

BACKENDS = ("egl", "osmesa")
FAST_FRAGMENT_SHADER = os.path.join(os.path.dirname(__file__), "shaders", "fast_mesh.frag")
_T_CV_GL = np.diag([1.0, -1.0, -1.0, 1.0])


def _import_pyrender(backend: str):
    if backend not in BACKENDS:
        raise InputError(f"render backend must be one of {', '.join(BACKENDS)}, got '{backend}'")
    current = os.environ.get("PYOPENGL_PLATFORM")
    if current is None:
        os.environ["PYOPENGL_PLATFORM"] = backend
    elif current != backend:
        if "pyrender" in sys.modules:
            raise RuntimeError(f"this process already renders with '{current}'; start a new process for "
                               f"'{backend}'")
        os.environ["PYOPENGL_PLATFORM"] = backend
    if not hasattr(np, "infty"):
        np.infty = np.inf  # pyrender 0.1.45 still uses the alias numpy 2 removed
    import pyrender

    return pyrender


def default_backend() -> str:
    return os.environ.get("ARMSIGHT_RENDER_BACKEND", os.environ.get("PYOPENGL_PLATFORM", "egl"))


class _InsertionOrderedSet(dict):
    """A set that iterates in insertion order (``a | b`` keeps it). pyrender keeps mesh and light nodes in
    plain sets, whose order follows memory addresses: it breaks draw-order ties by it, and sums the lights
    in the shader in that order, so a pixel's last bit could differ from run to run."""

    def add(self, item) -> None:
        self[item] = None

    def remove(self, item) -> None:
        del self[item]

    def discard(self, item) -> None:
        self.pop(item, None)


def _cache_uniform_locations(program) -> None:
    """pyrender looks every uniform's location up again on every draw (a GL call each, ~30 per primitive
    from Python); a linked program's locations never change, so remember them."""
    from OpenGL.GL import glGetUniformLocation

    locations: dict[str, int] = {}
    program._armsight_locations = locations
    set_uniform = program.set_uniform
    lookup = glGetUniformLocation

    def cached_lookup(program_id, name):
        loc = locations.get(name)
        if loc is None:
            loc = locations[name] = lookup(program_id, name)
        return loc

    import pyrender.shader_program as psp

    def set_uniform_cached(name, value, unsigned=False):
        psp.glGetUniformLocation = cached_lookup
        try:
            set_uniform(name, value, unsigned)
        finally:
            psp.glGetUniformLocation = lookup

    program.set_uniform = set_uniform_cached


def _single_sample_framebuffers(renderer) -> None:
    """Make a pyrender Renderer allocate its colour and depth buffers with one sample instead of 4x MSAA
    (it asks for 4 wherever it allocates): on llvmpipe that costs about 40 % of a colour pass, for edges
    that differ by a fraction of a grey level once a sensor blur is applied."""
    import pyrender.renderer as prr

    configure = renderer._configure_main_framebuffer

    def configure_single_sample():
        allocate = prr.glRenderbufferStorageMultisample
        prr.glRenderbufferStorageMultisample = lambda target, samples, fmt, w, h: allocate(target, 0, fmt, w, h)
        try:
            configure()
        finally:
            prr.glRenderbufferStorageMultisample = allocate

    renderer._configure_main_framebuffer = configure_single_sample


def _fast_seg_readback(renderer, seg_flag: int) -> None:
    """Make a pyrender Renderer read a SEG pass back as one channel of the index image and the depth
    linearised in one vectorised expression: the same operations as pyrender's reader,
    without its boolean-indexed copies and the two colour channels the index does not use."""
    import pyrender.renderer as prr
    from OpenGL.GL import GL_DEPTH_COMPONENT, GL_FLOAT, GL_RED, GL_UNSIGNED_BYTE, glReadPixels

    read = renderer._read_main_framebuffer

    def read_seg(scene, flags):
        if not flags & seg_flag or sys.platform == "darwin":
            return read(scene, flags)
        width, height = renderer._main_fb_dims[0], renderer._main_fb_dims[1]
        prr.glBindFramebuffer(prr.GL_READ_FRAMEBUFFER, renderer._main_fb_ms)
        prr.glBindFramebuffer(prr.GL_DRAW_FRAMEBUFFER, renderer._main_fb)
        prr.glBlitFramebuffer(0, 0, width, height, 0, 0, width, height, prr.GL_COLOR_BUFFER_BIT, prr.GL_LINEAR)
        prr.glBlitFramebuffer(0, 0, width, height, 0, 0, width, height, prr.GL_DEPTH_BUFFER_BIT, prr.GL_NEAREST)
        prr.glBindFramebuffer(prr.GL_READ_FRAMEBUFFER, renderer._main_fb)
        d = np.frombuffer(glReadPixels(0, 0, width, height, GL_DEPTH_COMPONENT, GL_FLOAT), np.float32)
        d = d.reshape(height, width)[::-1]
        cam = scene.main_camera_node.camera
        n, f = cam.znear, cam.zfar
        ndc = 2.0 * d - 1.0
        z = 2 * n / (1.0 - ndc) if f is None else (2.0 * n * f) / (f + n - ndc * (f - n))
        depth = np.where(d == 1.0, np.float32(0.0), z).astype(np.float32, copy=False)
        seg = np.frombuffer(glReadPixels(0, 0, width, height, GL_RED, GL_UNSIGNED_BYTE), np.uint8)
        return seg.reshape(height, width, 1)[::-1], depth

    renderer._read_main_framebuffer = read_seg


def _fast_shader_cache(pyrender):
    """A pyrender shader cache that compiles armsight's fast fragment shader in place of ``mesh.frag``."""

    class FastShaderCache(pyrender.shader_program.ShaderProgramCache):
        def get_program(self, vertex_shader, fragment_shader, geometry_shader=None, defines=None):
            if fragment_shader == "mesh.frag":
                fragment_shader = FAST_FRAGMENT_SHADER  # os.path.join keeps an absolute path as it is
            program = super().get_program(vertex_shader, fragment_shader, geometry_shader, defines)
            if not hasattr(program, "_armsight_locations"):
                _cache_uniform_locations(program)
            return program

    return FastShaderCache()


@dataclass(frozen=True)
class VirtualCamera:
    """Pinhole camera the scene is rendered through, and the maps back to the real (distorted) pixels."""

    pinhole: CameraIntrinsics
    map_x: np.ndarray | None  # (H, W) float32 pinhole-image x for each real pixel, None if no distortion
    map_y: np.ndarray | None


def virtual_camera(camera: CameraIntrinsics, supersample: int = 2, max_scale: float = 2.0) -> VirtualCamera:
    """The undistorted camera whose image covers all of ``camera``'s pixel rays.

    Its focal length is ``supersample`` times the real one, so a nearest-neighbour lookup along the rays (depth
    across edges) is off by at most 0.5 / supersample px.
    """
    if not camera.has_distortion:
        return VirtualCamera(camera, None, None)
    rays = undistorted_rays(camera)
    x, y = rays[..., 0], rays[..., 1]
    # cap the extent: strong barrel models can send corner rays far out
    lim_x = max_scale * max(camera.cx, camera.width - camera.cx) / camera.fx
    lim_y = max_scale * max(camera.cy, camera.height - camera.cy) / camera.fy
    x0, x1 = max(x.min(), -lim_x), min(x.max(), lim_x)
    y0, y1 = max(y.min(), -lim_y), min(y.max(), lim_y)
    fx, fy = camera.fx * supersample, camera.fy * supersample
    pad = 2.0
    cx = -x0 * fx + pad
    cy = -y0 * fy + pad
    width = int(np.ceil((x1 - x0) * fx + 2 * pad)) + 1
    height = int(np.ceil((y1 - y0) * fy + 2 * pad)) + 1
    pinhole = CameraIntrinsics(width, height, fx, fy, cx, cy)
    map_x = (x * fx + cx).astype(np.float32)
    map_y = (y * fy + cy).astype(np.float32)
    return VirtualCamera(pinhole, map_x, map_y)


class Renderer:
    """A pyrender scene of named objects seen by one OpenCV camera.

    Objects are added once (``add_object``) and posed per frame in the camera frame (``T_camera_object``).
    """

    def __init__(self, camera: CameraIntrinsics, backend: str | None = None, znear_m: float = 0.05,
                 zfar_m: float = 20.0, ambient: float = 0.3, supersample: int = 2, fast_shading: bool = False,
                 multisample: bool = True):
        self.backend = backend or default_backend()
        self._pr = _import_pyrender(self.backend)
        pr = self._pr
        self.camera = camera
        self.virtual = virtual_camera(camera, supersample)
        pin = self.virtual.pinhole
        self.scene = pr.Scene(bg_color=[0.0, 0.0, 0.0, 0.0], ambient_light=[ambient] * 3)
        for attr in ("_mesh_nodes", "_point_light_nodes", "_spot_light_nodes", "_directional_light_nodes"):
            setattr(self.scene, attr, _InsertionOrderedSet())
        cam = pr.IntrinsicsCamera(pin.fx, pin.fy, pin.cx + 0.5, pin.cy + 0.5, znear=znear_m, zfar=zfar_m)
        self._cam = cam
        self.scene.add(cam, pose=_T_CV_GL)
        self._renderer = pr.OffscreenRenderer(pin.width, pin.height)
        if fast_shading:
            self._renderer._renderer._program_cache = _fast_shader_cache(pr)
        if not multisample:
            _single_sample_framebuffers(self._renderer._renderer)
        _fast_seg_readback(self._renderer._renderer, pr.RenderFlags.SEG)
        self._supersample = supersample
        self._lights: list = []
        self._nodes: dict[str, list] = {}
        self._corners: dict = {}  # node -> (8, 3) bounding-box corners in the part's frame
        self._znear = znear_m
        # depth passes render only the window the objects project into; resizing needs framebuffer objects
        self._crop = self._renderer._platform.supports_framebuffers()

    def add_object(self, name: str, meshes_per_part: list[list], smooth: bool = False) -> None:
        """Add object ``name`` made of parts, each a list of trimesh meshes in the part's own frame."""
        if name in self._nodes:
            raise ValueError(f"object '{name}' already in the scene")
        pr = self._pr
        nodes = []
        for meshes in meshes_per_part:
            mesh = pr.Mesh.from_trimesh(meshes, smooth=smooth)
            node = self.scene.add(mesh, pose=np.eye(4))
            nodes.append(node)
            lo = np.min([m.bounds[0] for m in meshes], axis=0)
            hi = np.max([m.bounds[1] for m in meshes], axis=0)
            self._corners[node] = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                                            for z in (lo[2], hi[2])])
        self._nodes[name] = nodes

    def remove_object(self, name: str) -> None:
        """Take object ``name`` out of the scene (its GPU buffers go with pyrender's next render)."""
        for node in self._nodes.pop(name):
            self.scene.remove_node(node)
            self._corners.pop(node, None)

    def set_camera(self, camera: CameraIntrinsics) -> None:
        """Look through another camera (intrinsics, size, distortion) from the same pose."""
        self.camera = camera
        self.virtual = virtual_camera(camera, self._supersample)
        pin = self.virtual.pinhole
        self._cam.fx, self._cam.fy = pin.fx, pin.fy
        self._cam.cx, self._cam.cy = pin.cx + 0.5, pin.cy + 0.5
        self._renderer.viewport_width, self._renderer.viewport_height = pin.width, pin.height

    def add_directional_light(self, T_camera_light: np.ndarray, color_rgb=(1.0, 1.0, 1.0),
                              intensity: float = 3.0):
        """A directional light shining along the z axis of ``T_camera_light`` (an OpenCV-style frame)."""
        light = self._pr.DirectionalLight(color=np.asarray(color_rgb, float), intensity=float(intensity))
        node = self.scene.add(light, pose=T_camera_light @ _T_CV_GL)
        self._lights.append(node)
        return node

    def set_light_pose(self, node, T_camera_light: np.ndarray) -> None:
        """Move a directional light (a node ``add_directional_light`` returned) to ``T_camera_light``."""
        self.scene.set_pose(node, T_camera_light @ _T_CV_GL)

    def add_point_light(self, position_camera_m: np.ndarray, color_rgb=(1.0, 1.0, 1.0), intensity: float = 10.0):
        """A point light (intensity in candela: radiance falls with the squared distance), no shadows."""
        light = self._pr.PointLight(color=np.asarray(color_rgb, float), intensity=float(intensity))
        T = np.eye(4)
        T[:3, 3] = position_camera_m
        node = self.scene.add(light, pose=T)
        self._lights.append(node)
        return node

    def set_ambient(self, ambient: float) -> None:
        self.scene.ambient_light = np.array([ambient] * 3, float)

    def clear_lights(self) -> None:
        """Remove every light added so far."""
        for node in self._lights:
            self.scene.remove_node(node)
        self._lights = []

    def set_poses(self, name: str, T_camera_parts: np.ndarray) -> None:
        """Pose each part of object ``name``: (n_parts, 4, 4) in the camera frame."""
        nodes = self._nodes[name]
        if len(T_camera_parts) != len(nodes):
            raise ValueError(f"object '{name}' has {len(nodes)} parts, got {len(T_camera_parts)} poses")
        for node, T in zip(nodes, T_camera_parts):
            self.scene.set_pose(node, T)

    def set_visible(self, name: str, visible: bool) -> None:
        for node in self._nodes[name]:
            node.mesh.is_visible = visible

    def _to_real(self, image: np.ndarray, interpolation: int) -> np.ndarray:
        if self.virtual.map_x is None:
            return image
        return cv2.remap(image, self.virtual.map_x, self.virtual.map_y, interpolation,
                         borderMode=cv2.BORDER_CONSTANT, borderValue=0)

    def render_depth(self, objects: list[str] | None = None,
                     window_objects: list[str] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Depth (z, m, 0 = nothing) and an object-index image (0 = none, i + 1 = ``objects[i]``).

        ``objects`` defaults to all objects in insertion order; objects not listed are hidden.
        ``window_objects`` (EGL): render only the window these objects project into (default: all listed);
        outside it the result is 0, so the other objects count only where they are in front of these.
        """
        pr = self._pr
        objects = list(self._nodes) if objects is None else objects
        seg_map = {}
        hidden = []
        for name, nodes in self._nodes.items():
            if name in objects:
                index = objects.index(name) + 1
                for node in nodes:
                    seg_map[node] = (index, 0, 0)
            else:
                for node in nodes:
                    if node.mesh.is_visible:
                        node.mesh.is_visible = False
                        hidden.append(node)
        window_nodes = list(seg_map) if window_objects is None else \
            [n for name in window_objects for n in self._nodes[name]]
        window = self._window(window_nodes) if self._crop else None
        pin = self.virtual.pinhole
        try:
            if window is not None:
                x0, y0, w, h = window
                if w == 0:
                    return (np.zeros((self.camera.height, self.camera.width), np.float32),
                            np.zeros((self.camera.height, self.camera.width), np.uint8))
                self._set_viewport(x0, y0, w, h)
            elif self._crop:  # the whole image: undo an earlier pass's window
                self._set_viewport(0, 0, pin.width, pin.height)
            seg, depth = self._renderer.render(self.scene, flags=pr.RenderFlags.SEG, seg_node_map=seg_map)
        finally:
            for node in hidden:
                node.mesh.is_visible = True
        index = np.ascontiguousarray(seg[..., 0])
        depth = np.ascontiguousarray(depth, dtype=np.float32)
        if window is not None and window[2] > 0:
            x0, y0, w, h = window
            full_d = np.zeros((pin.height, pin.width), np.float32)
            full_i = np.zeros((pin.height, pin.width), np.uint8)
            full_d[y0:y0 + h, x0:x0 + w] = depth
            full_i[y0:y0 + h, x0:x0 + w] = index
            depth, index = full_d, full_i
        if self.virtual.map_x is None:
            return depth, index
        return self._resample_depth(depth, index)

    def _window(self, nodes: list) -> tuple[int, int, int, int] | None:
        """Pinhole-image window (x0, y0, w, h) holding the nodes' projected bounding boxes, in steps of 64 px;
        None for the whole image (a box reaches behind the near plane); w = 0 when nothing is in view."""
        pin = self.virtual.pinhole
        pts = []
        for node in nodes:
            if not node.mesh.is_visible:
                continue
            T = self.scene.get_pose(node)
            pts.append(self._corners[node] @ T[:3, :3].T + T[:3, 3])
        if not pts:
            return 0, 0, 0, 0
        p = np.concatenate(pts)
        if np.any(p[:, 2] <= self._znear):
            return None
        u = pin.fx * p[:, 0] / p[:, 2] + pin.cx
        v = pin.fy * p[:, 1] / p[:, 2] + pin.cy
        x0, x1 = max(int(np.floor(u.min())) - 2, 0), min(int(np.ceil(u.max())) + 3, pin.width)
        y0, y1 = max(int(np.floor(v.min())) - 2, 0), min(int(np.ceil(v.max())) + 3, pin.height)
        if x1 <= x0 or y1 <= y0:
            return 0, 0, 0, 0
        w = min(-(-(x1 - x0) // 64) * 64, pin.width)
        h = min(-(-(y1 - y0) // 64) * 64, pin.height)
        return min(x0, pin.width - w), min(y0, pin.height - h), w, h

    def _set_viewport(self, x0: int, y0: int, w: int, h: int) -> None:
        """Render only pinhole pixels [x0, x0 + w) x [y0, y0 + h): shift the principal point, resize."""
        pin = self.virtual.pinhole
        self._cam.cx = pin.cx + 0.5 - x0
        self._cam.cy = pin.cy + 0.5 - y0
        self._renderer.viewport_width = w
        self._renderer.viewport_height = h

    def _resample_depth(self, depth: np.ndarray, index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pinhole render -> distorted pixels. Bilinear coverage decides the silhouette (sub-pixel edges);
        depth is bilinear inside surfaces and nearest across depth edges, where blending would invent depth."""
        near_d = self._to_real(depth, cv2.INTER_NEAREST)
        near_i = self._to_real(index, cv2.INTER_NEAREST)
        cover = self._to_real((index > 0).astype(np.float32), cv2.INTER_LINEAR)
        lin_d = self._to_real(depth, cv2.INTER_LINEAR)
        inside = cover >= 0.5
        smooth = (cover > 0.999) & (np.abs(lin_d - near_d) < 0.005)
        out_d = np.where(smooth, lin_d, near_d)
        # pixels that coverage adds to the silhouette take the nearest foreground neighbour's values
        grow = inside & (near_i == 0)
        if np.any(grow):
            fg_i = cv2.dilate(near_i, np.ones((3, 3), np.uint8))
            fg_d = cv2.dilate(np.where(near_i > 0, near_d, 0).astype(np.float32), np.ones((3, 3), np.uint8))
            near_i = np.where(grow, fg_i, near_i)
            out_d = np.where(grow, fg_d, out_d)
        near_i = np.where(inside, near_i, 0).astype(near_i.dtype)
        out_d = np.where(near_i > 0, out_d, 0).astype(np.float32)
        return out_d, near_i

    def render_color(self, shadows: bool = False, scale: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
        """Colour (H, W, 3 uint8, RGB) and depth (m) of all visible objects, with lights and anti-aliasing.

        ``scale`` < 1 renders the virtual pinhole image at that fraction of its size before resampling (a
        fraction of the cost; 1 / supersample gives about the real image's resolution). Needs framebuffer
        resizing (EGL); without it the full size is rendered.
        """
        pr = self._pr
        flags = pr.RenderFlags.SHADOWS_DIRECTIONAL if shadows else pr.RenderFlags.NONE
        pin = self.virtual.pinhole
        if not self._crop:
            scale = 1.0
        if self._crop:
            self._set_viewport(0, 0, pin.width, pin.height)
        if scale != 1.0:
            w, h = int(np.ceil(pin.width * scale)), int(np.ceil(pin.height * scale))
            cam = self._cam
            cam.fx, cam.fy = pin.fx * scale, pin.fy * scale
            # OpenGL pixel centres sit at +0.5: pinhole pixel x maps to (x + 0.5) * scale - 0.5
            cam.cx, cam.cy = (pin.cx + 0.5) * scale, (pin.cy + 0.5) * scale
            self._renderer.viewport_width, self._renderer.viewport_height = w, h
        try:
            color, depth = self._renderer.render(self.scene, flags=flags)
        finally:
            if scale != 1.0:
                self._cam.fx, self._cam.fy = pin.fx, pin.fy
                self._set_viewport(0, 0, pin.width, pin.height)
        color = np.ascontiguousarray(color[..., :3])
        depth = np.ascontiguousarray(depth, dtype=np.float32)
        if scale == 1.0:
            return self._to_real(color, cv2.INTER_LINEAR), self._to_real(depth, cv2.INTER_NEAREST)
        if self.virtual.map_x is None:
            map_x, map_y = np.meshgrid(np.arange(pin.width, dtype=np.float32), np.arange(pin.height, dtype=np.float32))
        else:
            map_x, map_y = self.virtual.map_x, self.virtual.map_y
        map_x, map_y = (map_x + 0.5) * scale - 0.5, (map_y + 0.5) * scale - 0.5
        return (cv2.remap(color, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0),
                cv2.remap(depth, map_x, map_y, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0))

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.delete()
            self._renderer = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class RobotRenderer:
    """Renders one robot's mask and depth for joint values and ``T_camera_base`` (labelling's renderer).

    One draw per geometry (its parts merged, materials dropped: the pass writes only depth and an index) into
    single-sample buffers: the same pixels as per-part draws into pyrender's 4x MSAA buffers (the SEG pass
    rasterizes at pixel centres; depth within 5 um), at a sixth less render time with two labelling workers on
    llvmpipe (benchmarks/label_speed.py). ``keep_fraction`` < 1
    decimates each geometry to that fraction of its triangles (``meshes.simplified_parts``).
    """

    def __init__(self, robot_model, camera: CameraIntrinsics, mesh_set: str = "visual", backend: str | None = None,
                 keep_fraction: float = 1.0):
        import trimesh

        from .meshes import geometry_meshes, simplified_parts

        self.robot = robot_model
        self.mesh_set = mesh_set
        self.renderer = Renderer(camera, backend=backend, multisample=False)
        parts = geometry_meshes(robot_model.geometry_model(mesh_set))
        if keep_fraction < 1.0:
            parts = [simplified_parts(p, keep_fraction) for p in parts]
        parts = [[trimesh.util.concatenate([trimesh.Trimesh(m.vertices, m.faces, process=False) for m in p])]
                 for p in parts]
        self.renderer.add_object("robot", parts)

    def render(self, T_camera_base: np.ndarray, T_base_geometries: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Robot depth (m, 0 = background) and mask (bool) at the camera's full resolution."""
        self.renderer.set_poses("robot", T_camera_base @ T_base_geometries)
        depth, index = self.renderer.render_depth(["robot"])
        return depth, index > 0

    def close(self) -> None:
        self.renderer.close()
