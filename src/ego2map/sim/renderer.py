"""Headless rasteriser of a `Scene`: RGB, z-depth, instance and category images from an agent's pose.

It runs on moderngl with a standalone EGL context: Mesa's llvmpipe on a CPU, the NVIDIA driver on a GPU. One
context is shared by all renderers of a process; it is torn down before a fork and re-created on next use on
both sides, so renderers may be built before forking data-generation workers (each rebuilds its GL objects).

The scene is uploaded once as per-face-vertex arrays (flat normals, material colours and instance ids need no
index sharing) sorted by texture, so a frame with RGB is one draw per distinct texture; a frame without RGB is
a single draw of a shader that writes only depth and ids.

A scan (a scene with a `SemanticMesh`) has its labels on separate geometry: its instance image comes from a
second pass that draws that mesh alone, depth-tested against its own z-buffer, taking each pixel's id from
the mesh's id texture (nearest texel, never filtered) or from the face. Scenes without one take the
single-pass path above, unchanged.
"""

from __future__ import annotations

import ctypes
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import moderngl
import numpy as np

from ego2map.errors import RendererError
from ego2map.scenes.scene import Scene, SemanticMesh
from ego2map.sim.camera import CameraSpec, Pose, camera_position, projection_matrix, view_matrix

OUTPUTS = ("rgb", "depth", "semantic")
BACKGROUND_RGB = (0.85, 0.87, 0.9)
AMBIENT = 0.5
DIFFUSE = 0.5
BOUNCE = 0.3  # light reflected up from the floor, so that ceilings and undersides are not left in the dark
CLIP_NEAR = 0.01
CLIP_FAR = 1000.0
# Bilinear within the nearest mip level: trilinear filtering cost 10-15 % of the one-core frame rate
# (llvmpipe, 320×320, procedural house) for a difference that is hard to see.
TEXTURE_FILTER = (moderngl.LINEAR_MIPMAP_NEAREST, moderngl.LINEAR)

VERTEX_DTYPE = np.dtype(
    [("pos", np.float32, 3), ("normal", np.float32, 3), ("uv", np.float32, 2), ("color", np.float32, 3),
     ("instance", np.int32)]
)
VERTEX_FORMAT = "3f 3f 2f 3f 1i"
VERTEX_ATTRIBUTES = ("in_pos", "in_normal", "in_uv", "in_color", "in_instance")
# The depth-and-ids pass reads only the position and the instance id of the same interleaved buffer.
GEOMETRY_FORMAT = f"3f {VERTEX_DTYPE.fields['instance'][1] - VERTEX_DTYPE.fields['normal'][1]}x 1i"
GEOMETRY_ATTRIBUTES = ("in_pos", "in_instance")

SEMANTIC_DTYPE = np.dtype([("pos", np.float32, 3), ("uv", np.float32, 2), ("instance", np.int32)])
SEMANTIC_FORMAT = "3f 2f 1i"
SEMANTIC_ATTRIBUTES = ("in_pos", "in_uv", "in_instance")

_VERTEX_SHADER = """
layout(std140) uniform Frame {
    mat4 u_view_proj;
    vec4 u_view_z;  // third row of the view matrix: view-space z of a world point
    vec4 u_eye;
};
in vec3 in_pos;
in int in_instance;
out float v_depth;
flat out int v_instance;
#ifdef WITH_RGB
uniform vec3 u_to_light;
uniform float u_ambient;
uniform float u_diffuse;
uniform float u_bounce;
in vec3 in_normal;
in vec2 in_uv;
in vec3 in_color;
out vec2 v_uv;
flat out vec3 v_color;
#endif
void main() {
    vec4 p = vec4(in_pos, 1.0);
    gl_Position = u_view_proj * p;
    v_depth = -dot(u_view_z, p);
    v_instance = in_instance;
#ifdef WITH_RGB
    // Double-sided: light the side the camera sees (face windings of scans are inconsistent).
    vec3 n = dot(in_normal, u_eye.xyz - in_pos) < 0.0 ? -in_normal : in_normal;
    v_color = in_color * (u_ambient + u_diffuse * max(dot(n, u_to_light), 0.0) + u_bounce * max(-n.y, 0.0));
    v_uv = in_uv;
#endif
}
"""

_FRAGMENT_SHADER = """
uniform vec2 u_depth_range;
in float v_depth;
flat in int v_instance;
#ifdef WITH_RGB
uniform sampler2D u_texture;
in vec2 v_uv;
flat in vec3 v_color;
layout(location = 0) out vec4 f_color;
layout(location = 1) out float f_depth;
layout(location = 2) out int f_instance;
#else
layout(location = 0) out float f_depth;
layout(location = 1) out int f_instance;
#endif
void main() {
#ifdef WITH_RGB
    f_color = vec4(v_color * texture(u_texture, v_uv).rgb, 1.0);
#endif
    f_depth = clamp(v_depth, u_depth_range.x, u_depth_range.y);
    f_instance = v_instance;
}
"""

_SEMANTIC_VERTEX_SHADER = """
layout(std140) uniform Frame {
    mat4 u_view_proj;
    vec4 u_view_z;
    vec4 u_eye;
};
in vec3 in_pos;
in vec2 in_uv;
in int in_instance;
out vec2 v_uv;
flat out int v_instance;
void main() {
    gl_Position = u_view_proj * vec4(in_pos, 1.0);
    v_uv = in_uv;
    v_instance = in_instance;
}
"""

_SEMANTIC_FRAGMENT_SHADER = """
uniform isampler2D u_ids;
uniform bool u_textured;
in vec2 v_uv;
flat in int v_instance;
layout(location = 0) out int f_instance;
void main() {
    f_instance = u_textured ? texture(u_ids, v_uv).r : v_instance;
}
"""

# std140 ``Frame`` block: mat4 view-projection, vec4 view-z row, vec4 eye position.
_UBO_FLOATS = 24

_CONTEXT: moderngl.Context | None = None
_CONTEXT_PID = -1


def gl_context() -> moderngl.Context:
    """The process's shared headless OpenGL context, created on first use.

    Before the process forks, the context is destroyed and EGL terminated (an at-fork hook): llvmpipe's
    rasteriser threads do not survive a fork, and a child that inherits the display hangs on its first draw.
    Parent and child then each create a new context on next use, and renderers rebuild their GL objects.
    """
    global _CONTEXT, _CONTEXT_PID
    if _CONTEXT is None or os.getpid() != _CONTEXT_PID:
        try:
            _CONTEXT = moderngl.create_standalone_context(require=330, backend="egl")
        except Exception as exc:  # moderngl and glcontext raise plain Exceptions of many kinds
            reason = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
            raise RendererError(
                "could not create a headless OpenGL (EGL) context: install libegl1 libgl1-mesa-dri "
                f"libegl-mesa0 (Debian/Ubuntu) or an NVIDIA driver ({reason})"
            ) from None
        _CONTEXT_PID = os.getpid()
    return _CONTEXT


def gl_context_if_live() -> moderngl.Context | None:
    """The shared context if this process has one, without creating it."""
    return _CONTEXT if os.getpid() == _CONTEXT_PID else None


def _terminate_before_fork() -> None:
    global _CONTEXT
    ctx = gl_context_if_live()
    if ctx is None:
        return
    # The soname glcontext loaded; find_library would spawn ldconfig inside the fork hook.
    egl = ctypes.CDLL("libEGL.so.1")
    egl.eglGetCurrentDisplay.restype = ctypes.c_void_p
    egl.eglMakeCurrent.argtypes = [ctypes.c_void_p] * 4
    egl.eglTerminate.argtypes = [ctypes.c_void_p]
    display = egl.eglGetCurrentDisplay()
    ctx.release()
    if display:
        # Terminating the display, not just releasing the context, is what joins the rasteriser threads.
        egl.eglMakeCurrent(display, None, None, None)
        egl.eglTerminate(display)
    _CONTEXT = None


os.register_at_fork(before=_terminate_before_fork)


@dataclass
class Frame:
    """Rendered images; each is ``None`` when not requested. `Renderer.render_batch` adds a leading axis.

    ``rgb`` uint8 (H, W, 3); ``depth`` float32 (H, W) z-depth in metres clamped to the camera's range
    (background reads the maximum); ``instance`` int32 (H, W), 0 where no geometry; ``category`` int32 (H, W)
    mpcat40 ids. Row 0 is the image top, column 0 its left.
    """

    rgb: np.ndarray | None = None
    depth: np.ndarray | None = None
    instance: np.ndarray | None = None
    category: np.ndarray | None = None

    def __getitem__(self, index: int | slice) -> Frame:
        """One frame, or a run of frames, of a batch (views, not copies)."""
        return Frame(*(None if a is None else a[index] for a in (self.rgb, self.depth, self.instance,
                                                                  self.category)))


@dataclass
class ExpandedMesh:
    """A scene as per-face-vertex records sorted by texture, and the draw ranges that follow from it.

    ``textures`` lists the images to upload (the scene's, then a 1×1 white one for untextured materials),
    each flipped so its rows run bottom-up as OpenGL expects of UVs with v up; ``draws`` holds
    ``(texture index, first vertex, vertex count)`` for every texture that has faces.
    """

    vertices: np.ndarray  # (3F,) VERTEX_DTYPE
    textures: list[np.ndarray]
    draws: list[tuple[int, int, int]]


def expand_scene(scene: Scene) -> ExpandedMesh:
    """Expand a scene into the vertex records the renderer uploads."""
    white = len(scene.textures)
    mat_texture = np.array([white if m.texture is None else m.texture for m in scene.materials], np.int64)
    mat_color = np.array([m.color for m in scene.materials], np.float32).reshape(-1, 3)
    face_texture = mat_texture[scene.face_material]
    order = np.argsort(face_texture, kind="stable")
    faces = scene.faces[order]
    vertices = np.empty(3 * len(faces), VERTEX_DTYPE)
    vertices["pos"] = scene.vertices[faces.reshape(-1)]
    vertices["uv"] = scene.uvs[faces.reshape(-1)]
    vertices["normal"] = np.repeat(scene.face_normals()[order], 3, axis=0)
    vertices["color"] = np.repeat(mat_color[scene.face_material[order]], 3, axis=0)
    vertices["instance"] = np.repeat(scene.face_instance[order], 3)
    sorted_texture = face_texture[order]
    textures_used, starts, counts = np.unique(sorted_texture, return_index=True, return_counts=True)
    draws = [(int(t), 3 * int(s), 3 * int(c)) for t, s, c in zip(textures_used, starts, counts)]
    images = [np.ascontiguousarray(t[::-1]) for t in scene.textures]
    images.append(np.full((1, 1, 3), 255, np.uint8))
    return ExpandedMesh(vertices=vertices, textures=images, draws=draws)


@dataclass
class ExpandedSemantic:
    """A semantic mesh as per-face-vertex records sorted by id texture (untextured faces first).

    ``textures`` are the id images flipped bottom-up like `ExpandedMesh.textures`; ``draws`` holds
    ``(texture index or -1 for per-face ids, first vertex, vertex count)``.
    """

    vertices: np.ndarray  # (3F,) SEMANTIC_DTYPE
    textures: list[np.ndarray]
    draws: list[tuple[int, int, int]]


def expand_semantic(mesh: SemanticMesh) -> ExpandedSemantic:
    """Expand a semantic mesh into the vertex records of the renderer's instance pass."""
    order = np.argsort(mesh.face_texture, kind="stable")
    corners = mesh.faces[order].reshape(-1)
    vertices = np.empty(len(corners), SEMANTIC_DTYPE)
    vertices["pos"] = mesh.vertices[corners]
    vertices["uv"] = mesh.uvs[corners]
    vertices["instance"] = np.repeat(mesh.face_instance[order], 3)
    used, starts, counts = np.unique(mesh.face_texture[order], return_index=True, return_counts=True)
    draws = [(int(t), 3 * int(a), 3 * int(c)) for t, a, c in zip(used, starts, counts)]
    return ExpandedSemantic(vertices, [np.ascontiguousarray(t[::-1]) for t in mesh.id_textures], draws)


class Renderer:
    """Renders one scene from many poses; GL objects are created once and reused for every frame.

    The camera's resolution, field of view and depth range can be changed with `set_spec`, which re-creates
    only the render targets. A renderer survives a fork: in the parent and in the child it re-uploads the
    scene on its next use (see `gl_context`). Use as a context manager, or call `close`, to release the GL
    objects.
    """

    def __init__(self, scene: Scene, spec: CameraSpec | None = None) -> None:
        self.scene = scene
        self.spec = spec or CameraSpec()
        self._lut = scene.category_lut()
        self._ctx: moderngl.Context | None = None
        self._closed = False
        self._build()

    def _build(self) -> None:
        """Upload the scene; create programs, vertex arrays, textures and render targets in the context."""
        self._ctx = ctx = gl_context()
        mesh = expand_scene(self.scene)
        self._n_vertices = len(mesh.vertices)
        # A zero-size buffer is an error in GL; an empty scene keeps one unused record.
        self._vbo = ctx.buffer(mesh.vertices.tobytes() if self._n_vertices else bytes(VERTEX_DTYPE.itemsize))
        self._ubo = ctx.buffer(reserve=_UBO_FLOATS * 4)
        self._rgb_prog = self._program("#define WITH_RGB\n")
        self._geo_prog = self._program("")
        light = -np.asarray(self.scene.light_dir, np.float64)
        light /= max(np.linalg.norm(light), 1e-12)
        self._rgb_prog["u_to_light"].value = tuple(light)
        self._rgb_prog["u_ambient"].value = AMBIENT if self.scene.lit else 1.0
        self._rgb_prog["u_diffuse"].value = DIFFUSE if self.scene.lit else 0.0
        self._rgb_prog["u_bounce"].value = BOUNCE if self.scene.lit else 0.0
        self._rgb_prog["u_texture"].value = 0
        self._rgb_vao = ctx.vertex_array(self._rgb_prog, [(self._vbo, VERTEX_FORMAT, *VERTEX_ATTRIBUTES)])
        self._geo_vao = ctx.vertex_array(self._geo_prog, [(self._vbo, GEOMETRY_FORMAT, *GEOMETRY_ATTRIBUTES)])
        self._textures = []
        for image in mesh.textures:
            tex = ctx.texture((image.shape[1], image.shape[0]), 3, image.tobytes())
            tex.build_mipmaps()
            tex.filter = TEXTURE_FILTER
            self._textures.append(tex)
        self._draws = [(self._textures[t], first, count) for t, first, count in mesh.draws]
        self._scene_objects = [self._rgb_vao, self._geo_vao, self._rgb_prog, self._geo_prog, self._vbo,
                               self._ubo, *self._textures]
        self._sem_draws = None if self.scene.semantic is None else self._build_semantic(self.scene.semantic)
        self._targets: list = []
        self._make_targets()

    def _build_semantic(self, semantic: SemanticMesh) -> list[tuple[moderngl.Texture | None, int, int]]:
        """Upload the semantic mesh and its id textures; the draws of the instance pass."""
        ctx, mesh = self._ctx, expand_semantic(semantic)
        vbo = ctx.buffer(mesh.vertices.tobytes() if len(mesh.vertices) else bytes(SEMANTIC_DTYPE.itemsize))
        self._sem_prog = ctx.program(vertex_shader="#version 330\n" + _SEMANTIC_VERTEX_SHADER,
                                     fragment_shader="#version 330\n" + _SEMANTIC_FRAGMENT_SHADER)
        self._sem_prog["Frame"].binding = 0
        self._sem_prog["u_ids"].value = 0
        self._sem_vao = ctx.vertex_array(self._sem_prog, [(vbo, SEMANTIC_FORMAT, *SEMANTIC_ATTRIBUTES)])
        ids = []
        for image in mesh.textures:
            tex = ctx.texture((image.shape[1], image.shape[0]), 1, image.tobytes(), dtype="i4")
            tex.filter = (moderngl.NEAREST, moderngl.NEAREST)  # ids must never be blended
            ids.append(tex)
        self._scene_objects += [self._sem_vao, self._sem_prog, vbo, *ids]
        return [(None if t < 0 else ids[t], first, count) for t, first, count in mesh.draws]

    def _semantic_pass(self, out: np.ndarray) -> None:
        """Draw the semantic mesh alone into the id buffer (its own cleared z-buffer) and read it into ``out``."""
        target = self._clear_instance
        target.clear(depth=1.0)
        target.use()
        for tex, first, count in self._sem_draws:
            self._sem_prog["u_textured"].value = tex is not None
            if tex is not None:
                tex.use(0)
            self._sem_vao.render(moderngl.TRIANGLES, vertices=count, first=first)
        target.read_into(out, components=1, attachment=0, dtype="i4")

    def _program(self, defines: str) -> moderngl.Program:
        head = "#version 330\n" + defines
        prog = self._ctx.program(vertex_shader=head + _VERTEX_SHADER, fragment_shader=head + _FRAGMENT_SHADER)
        prog["Frame"].binding = 0
        return prog

    def _make_targets(self) -> None:
        """(Re-)create the render targets and camera uniforms for ``self.spec``."""
        for obj in self._targets:
            obj.release()
        spec, ctx = self.spec, self._ctx
        size = (spec.width, spec.height)
        color = ctx.renderbuffer(size, 4)
        depth = ctx.renderbuffer(size, 1, dtype="f4")
        instance = ctx.renderbuffer(size, 1, dtype="i4")
        zbuffer = ctx.depth_renderbuffer(size)
        self._rgb_fbo = ctx.framebuffer([color, depth, instance], zbuffer)
        self._geo_fbo = ctx.framebuffer([depth, instance], zbuffer)
        # Each attachment needs its own clear value and moderngl clears all attachments of a framebuffer with
        # one colour, so each is cleared through a framebuffer of its own. The id buffer is cleared with 0.0,
        # whose bits are integer 0.
        self._clear_color = ctx.framebuffer([color])
        self._clear_depth = ctx.framebuffer([depth])
        self._clear_instance = ctx.framebuffer([instance], zbuffer)
        self._targets = [self._rgb_fbo, self._geo_fbo, self._clear_color, self._clear_depth,
                         self._clear_instance, color, depth, instance, zbuffer]
        near = min(CLIP_NEAR, 0.5 * spec.min_depth)
        self._proj = projection_matrix(spec, near, CLIP_FAR).astype(np.float64)
        for prog in (self._rgb_prog, self._geo_prog):
            prog["u_depth_range"].value = (spec.min_depth, spec.max_depth)

    def _ensure_live(self) -> None:
        """Raise when closed; rebuild the GL objects when the process's context changed (after a fork)."""
        if self._closed:
            raise RendererError("this Renderer is closed; create a new one")
        if self._ctx is not gl_context():
            self._build()

    def set_spec(self, spec: CameraSpec) -> None:
        """Switch to another camera (size, field of view, height, depth range): new render targets."""
        self._ensure_live()
        self.spec = spec
        self._make_targets()

    def render(self, pose: Pose, outputs: Iterable[str] = OUTPUTS) -> Frame:
        """Render one pose; ``outputs`` picks among ``"rgb"``, ``"depth"`` and ``"semantic"`` (ids)."""
        return self.render_batch([pose], outputs)[0]

    def render_batch(self, poses: Sequence[Pose], outputs: Iterable[str] = OUTPUTS,
                     out: Frame | None = None) -> Frame:
        """Render many poses into arrays with a leading batch axis (``out``'s, when given, else new ones).

        Images that ``outputs`` leaves out are ``None`` in a new frame and left untouched in ``out``. Reuse
        ``out`` across calls where speed matters: first-touching fresh pages can cost as much as rendering.
        """
        want = set(outputs)
        if not want or want - set(OUTPUTS):
            raise RendererError(f"render outputs must be a non-empty subset of {OUTPUTS}, got {sorted(want)}")
        self._ensure_live()
        n, h, w = len(poses), self.spec.height, self.spec.width
        frame = out if out is not None else Frame(
            rgb=np.empty((n, h, w, 3), np.uint8) if "rgb" in want else None,
            depth=np.empty((n, h, w), np.float32) if "depth" in want else None,
            instance=np.empty((n, h, w), np.int32) if "semantic" in want else None,
            category=np.empty((n, h, w), np.int32) if "semantic" in want else None,
        )
        self._check_out(frame, want, n)
        with_rgb, with_depth, with_sem = "rgb" in want, "depth" in want, "semantic" in want
        fbo, vao = (self._rgb_fbo, self._rgb_vao) if with_rgb else (self._geo_fbo, self._geo_vao)
        depth_at, inst_at = (1, 2) if with_rgb else (0, 1)
        uniforms = self._frame_uniforms(poses)
        self._ctx.enable_only(moderngl.DEPTH_TEST)
        self._ubo.bind_to_uniform_block(0)
        bg, max_depth = BACKGROUND_RGB, self.spec.max_depth
        sem_pass = with_sem and self._sem_draws is not None
        main_pass = with_rgb or with_depth or not sem_pass
        for i in range(n):
            self._ubo.write(uniforms[i])
            if main_pass:
                if with_rgb:
                    self._clear_color.clear(*bg, 1.0)
                self._clear_depth.clear(max_depth)
                self._clear_instance.clear(depth=1.0)
                fbo.use()
                if with_rgb:
                    for tex, first, count in self._draws:
                        tex.use(0)
                        vao.render(moderngl.TRIANGLES, vertices=count, first=first)
                    fbo.read_into(frame.rgb[i], components=3, attachment=0)
                else:
                    vao.render(moderngl.TRIANGLES, vertices=self._n_vertices)
                if with_depth:
                    fbo.read_into(frame.depth[i], components=1, attachment=depth_at, dtype="f4")
                if with_sem and not sem_pass:
                    fbo.read_into(frame.instance[i], components=1, attachment=inst_at, dtype="i4")
            if sem_pass:
                self._semantic_pass(frame.instance[i])
        if with_sem:
            # Ids come from the scene's faces or id textures, which `Scene.validate` checked against the table;
            # "clip" skips numpy's bounds copy.
            np.take(self._lut, frame.instance, out=frame.category, mode="clip")
        return frame

    def _frame_uniforms(self, poses: Sequence[Pose]) -> np.ndarray:
        """Per-pose contents of the std140 ``Frame`` block: view-projection, view-z row, eye position."""
        data = np.zeros((len(poses), _UBO_FLOATS), np.float32)
        for i, pose in enumerate(poses):
            view = view_matrix(pose, self.spec).astype(np.float64)
            data[i, :16] = (self._proj @ view).T.reshape(-1)  # GLSL reads matrices column by column
            data[i, 16:20] = view[2]
            data[i, 20:23] = camera_position(pose, self.spec)
        return data

    def _check_out(self, frame: Frame, want: set[str], n: int) -> None:
        h, w = self.spec.height, self.spec.width
        expected = {"rgb": ((n, h, w, 3), np.uint8), "depth": ((n, h, w), np.float32),
                    "instance": ((n, h, w), np.int32), "category": ((n, h, w), np.int32)}
        needed = [name for name in expected if (name if name in OUTPUTS else "semantic") in want]
        for name in needed:
            a = getattr(frame, name)
            shape, dtype = expected[name]
            if a is None or a.shape != shape or a.dtype != dtype or not a.flags.c_contiguous:
                got = None if a is None else (a.shape, a.dtype)
                raise RendererError(f"out.{name} must be a C-contiguous {np.dtype(dtype)} array of shape "
                                    f"{shape}, got {got}")

    def close(self) -> None:
        """Release the GL objects (the shared context stays); closing twice is harmless."""
        if not self._closed and self._ctx is gl_context_if_live():
            for obj in [*self._targets, *self._scene_objects]:
                obj.release()
        self._closed = True
        self._targets, self._scene_objects, self._textures, self._draws = [], [], [], []
        self._sem_draws = None

    def __enter__(self) -> Renderer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
