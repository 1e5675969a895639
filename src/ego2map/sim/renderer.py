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

A mesh of more than `CHUNK_TRIANGLES` triangles (a scan) is also sorted, within each texture's range, by the
x–z grid cell of its faces' centroids, and every (texture, cell) chunk keeps its bounding box. Each frame
then draws only the chunks whose box is not wholly outside the camera's frustum, adjacent ones merged into
one draw. Culling changes no pixel: a triangle outside the frustum yields no fragment, and the chunks left
are drawn in buffer order, so every depth test sees the fragments it would see drawing everything. The sort
itself is stable (faces keep their order within a cell) but moves faces of different cells past each other,
and where two faces tie in the z-buffer (along a crease seen edge-on) the first drawn wins; so on a chunked
mesh such rare pixels may show the other face than on the unsorted buffer.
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
# Meshes above this many triangles are drawn in frustum-culled chunks. Procedural houses (a few 1000 to 10k
# triangles) stay below: there clears and read-backs dominate, and forced chunking gained nothing measurable
# (llvmpipe, one core, 320×320: 138 vs 140 frames/s with 30 % of the triangles drawn), so they keep their
# original face order and the single draw per texture that `bench/render_fps.py` compares with bare moderngl.
CHUNK_TRIANGLES = 100_000
# Edge of the x–z grid cells of chunks, in metres. Smaller cells follow the frustum more closely but multiply
# chunks and draw calls: in bench/scan_load.py's house 0.5 / 1 / 2 m cells draw 23 / 24 / 27 % of the
# triangles (a per-triangle test: 18 %); 1 m keeps a house to hundreds of chunks per texture.
CHUNK_CELL = 1.0
# Boxes are grown by this much (metres) against every frustum plane, so that float32 clipping on the device
# can never keep a triangle that the float64 test dropped.
CULL_MARGIN = 0.01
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
class Chunks:
    """Spatial chunks of a sorted vertex buffer: consecutive, gap-free vertex ranges in buffer order.

    Chunk ``c`` spans vertices ``first[c] : first[c] + count[c]``, lies inside the box ``lo[c]``–``hi[c]`` and
    belongs to draw ``draw[c]`` (an index into the mesh's ``draws``, i.e. one texture).
    """

    first: np.ndarray  # (C,) int64
    count: np.ndarray  # (C,) int64
    lo: np.ndarray  # (C, 3) float64
    hi: np.ndarray  # (C, 3) float64
    draw: np.ndarray  # (C,) int64


@dataclass
class ExpandedMesh:
    """A scene as per-face-vertex records sorted by texture, and the draw ranges that follow from it.

    ``textures`` lists the images to upload (the scene's, then a 1×1 white one for untextured materials),
    each flipped so its rows run bottom-up as OpenGL expects of UVs with v up; ``draws`` holds
    ``(texture index, first vertex, vertex count)`` for every texture that has faces; ``chunks`` splits them
    by grid cell when the mesh was expanded with one.
    """

    vertices: np.ndarray  # (3F,) VERTEX_DTYPE
    textures: list[np.ndarray]
    draws: list[tuple[int, int, int]]
    chunks: Chunks | None = None


def _face_order(vertices: np.ndarray, faces: np.ndarray, group: np.ndarray,
                cell: float | None) -> tuple[np.ndarray, np.ndarray]:
    """Stable face order by ``group`` (the texture), then by x–z grid cell of the centroid when ``cell`` is
    given; and each sorted face's sort key (its chunk: equal keys are one chunk)."""
    group = group.astype(np.int64) - (group.min() if len(group) else 0)
    key = group
    if cell is not None and len(faces):
        xz = vertices[:, [0, 2]]
        centroid = (xz[faces[:, 0]] + xz[faces[:, 1]] + xz[faces[:, 2]]) / np.float32(3)
        ij = np.floor((centroid - centroid.min(0)) / cell).astype(np.int64)
        n_i, n_j = ij.max(0) + 1
        # x varies fastest: the cells of a row are neighbours in the buffer, so a view's visible cells merge
        # into a few draws.
        key = (group * n_j + ij[:, 1]) * n_i + ij[:, 0]
    order = np.argsort(key, kind="stable")
    return order, key[order]


def _chunks(pos: np.ndarray, sorted_key: np.ndarray, sorted_group: np.ndarray) -> Chunks:
    """Chunks of a buffer whose faces (corner positions ``pos`` (3F, 3), in buffer order) carry sorted keys."""
    face_first = np.flatnonzero(np.diff(sorted_key, prepend=sorted_key[:1] - 1))
    face_count = np.diff(np.r_[face_first, len(sorted_key)])
    lo = np.minimum.reduceat(pos, 3 * face_first).astype(np.float64)
    hi = np.maximum.reduceat(pos, 3 * face_first).astype(np.float64)
    _, draw = np.unique(sorted_group[face_first], return_inverse=True)
    return Chunks(3 * face_first.astype(np.int64), 3 * face_count.astype(np.int64), lo, hi, draw.astype(np.int64))


def expand_scene(scene: Scene, cell: float | None = None) -> ExpandedMesh:
    """Expand a scene into the vertex records the renderer uploads; chunked by ``cell``-metre cells if given."""
    white = len(scene.textures)
    mat_texture = np.array([white if m.texture is None else m.texture for m in scene.materials], np.int64)
    mat_color = np.array([m.color for m in scene.materials], np.float32).reshape(-1, 3)
    face_texture = mat_texture[scene.face_material]
    order, key = _face_order(scene.vertices, scene.faces, face_texture, cell)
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
    chunks = None if cell is None else _chunks(vertices["pos"], key, sorted_texture)
    return ExpandedMesh(vertices=vertices, textures=images, draws=draws, chunks=chunks)


@dataclass
class ExpandedSemantic:
    """A semantic mesh as per-face-vertex records sorted by id texture (untextured faces first).

    ``textures`` are the id images flipped bottom-up like `ExpandedMesh.textures`; ``draws`` holds
    ``(texture index or -1 for per-face ids, first vertex, vertex count)``; ``chunks`` as in `ExpandedMesh`.
    """

    vertices: np.ndarray  # (3F,) SEMANTIC_DTYPE
    textures: list[np.ndarray]
    draws: list[tuple[int, int, int]]
    chunks: Chunks | None = None


def expand_semantic(mesh: SemanticMesh, cell: float | None = None) -> ExpandedSemantic:
    """Expand a semantic mesh into the vertex records of the renderer's instance pass (chunked as above)."""
    order, key = _face_order(mesh.vertices, mesh.faces, mesh.face_texture, cell)
    corners = mesh.faces[order].reshape(-1)
    vertices = np.empty(len(corners), SEMANTIC_DTYPE)
    vertices["pos"] = mesh.vertices[corners]
    vertices["uv"] = mesh.uvs[corners]
    vertices["instance"] = np.repeat(mesh.face_instance[order], 3)
    sorted_texture = mesh.face_texture[order]
    used, starts, counts = np.unique(sorted_texture, return_index=True, return_counts=True)
    draws = [(int(t), 3 * int(a), 3 * int(c)) for t, a, c in zip(used, starts, counts)]
    chunks = None if cell is None else _chunks(vertices["pos"], key, sorted_texture)
    return ExpandedSemantic(vertices, [np.ascontiguousarray(t[::-1]) for t in mesh.id_textures], draws, chunks)


def frustum_planes(view_proj: np.ndarray) -> np.ndarray:
    """The clip volume of a view-projection matrix as six world-space planes (4-vectors with unit normals;
    a point ``x`` is inside where ``plane[:3] · x + plane[3] ≥ 0``): left, right, bottom, top, near, far."""
    m = np.asarray(view_proj, np.float64)
    planes = np.stack([m[3] + m[0], m[3] - m[0], m[3] + m[1], m[3] - m[1], m[3] + m[2], m[3] - m[2]])
    return planes / np.linalg.norm(planes[:, :3], axis=1, keepdims=True)


def boxes_in_frustum(lo: np.ndarray, hi: np.ndarray, planes: np.ndarray,
                     margin: float = CULL_MARGIN) -> np.ndarray:
    """Which boxes (``lo``, ``hi`` (N, 3)) are not wholly outside one of the ``planes``, grown by ``margin``.

    Conservative: a box outside one plane holds only triangles that clipping removes entirely, while a box
    outside the frustum near a corner, outside no single plane, is kept.
    """
    centre, half = (lo + hi) * 0.5, (hi - lo) * 0.5
    reach = centre @ planes[:, :3].T + planes[:, 3] + half @ np.abs(planes[:, :3]).T  # the box's farthest corner
    return (reach >= -margin).all(axis=1)


class _DrawList:
    """The draw ranges of one uploaded vertex buffer, whole or frustum-culled by chunk."""

    def __init__(self, draws: list[tuple[moderngl.Texture | None, int, int]], chunks: Chunks | None) -> None:
        self.draws = draws
        self.chunks = chunks
        self.n_vertices = sum(count for _, _, count in draws)
        if chunks is not None:
            # A chunk that begins another texture's range must begin a draw of its own.
            self._new_draw = np.r_[True, chunks.draw[1:] != chunks.draw[:-1]]

    def _runs(self, planes: np.ndarray, by_texture: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(first chunk, first vertex, vertex count) of every merged run of visible chunks."""
        c = self.chunks
        seen = boxes_in_frustum(c.lo, c.hi, planes)
        cut = self._new_draw if by_texture else np.zeros(len(seen), bool)
        begin = seen & (cut | ~np.r_[False, seen[:-1]])
        end = seen & (np.r_[cut[1:], True] | ~np.r_[seen[1:], False])
        b, e = np.flatnonzero(begin), np.flatnonzero(end)
        first = c.first[b]
        return b, first, c.first[e] + c.count[e] - first

    def textured(self, planes: np.ndarray | None) -> list[tuple[moderngl.Texture | None, int, int]]:
        """``(texture, first vertex, vertex count)`` draws for a frame (all of them when ``planes`` is None)."""
        if planes is None or self.chunks is None:
            return self.draws
        b, first, count = self._runs(planes, by_texture=True)
        draw = self.chunks.draw[b]
        return [(self.draws[d][0], f, n) for d, f, n in zip(draw.tolist(), first.tolist(), count.tolist())]

    def spans(self, planes: np.ndarray | None) -> list[tuple[int, int]]:
        """``(first vertex, vertex count)`` draws for a frame that needs no texture."""
        if planes is None or self.chunks is None:
            return [(0, self.n_vertices)]
        _, first, count = self._runs(planes, by_texture=False)
        return list(zip(first.tolist(), count.tolist()))

    def drawn(self, planes: np.ndarray) -> int:
        """How many vertices a frame with these planes draws."""
        return sum(n for _, n in self.spans(planes))


class Renderer:
    """Renders one scene from many poses; GL objects are created once and reused for every frame.

    The camera's resolution, field of view and depth range can be changed with `set_spec`, which re-creates
    only the render targets. A renderer survives a fork: in the parent and in the child it re-uploads the
    scene on its next use (see `gl_context`). Use as a context manager, or call `close`, to release the GL
    objects.

    A mesh (RGB or semantic) of more than ``chunk_triangles`` triangles is split into ``chunk_cell``-metre
    grid chunks that each frame culls against the view frustum (see the module notes); ``None`` never splits.
    """

    def __init__(self, scene: Scene, spec: CameraSpec | None = None, *,
                 chunk_triangles: int | None = CHUNK_TRIANGLES, chunk_cell: float = CHUNK_CELL) -> None:
        if not chunk_cell > 0:
            raise RendererError(f"chunk_cell must be positive, got {chunk_cell}")
        self.scene = scene
        self.spec = spec or CameraSpec()
        self._chunk_triangles, self._chunk_cell = chunk_triangles, chunk_cell
        self._lut = scene.category_lut()
        self._ctx: moderngl.Context | None = None
        self._closed = False
        self._build()

    def _build(self) -> None:
        """Upload the scene; create programs, vertex arrays, textures and render targets in the context."""
        self._ctx = ctx = gl_context()
        mesh = expand_scene(self.scene, self._cell_for(len(self.scene.faces)))
        # A zero-size buffer is an error in GL; an empty scene keeps one unused record.
        self._vbo = ctx.buffer(mesh.vertices.tobytes() if len(mesh.vertices) else bytes(VERTEX_DTYPE.itemsize))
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
        self._draws = _DrawList([(self._textures[t], first, count) for t, first, count in mesh.draws],
                                mesh.chunks)
        self._scene_objects = [self._rgb_vao, self._geo_vao, self._rgb_prog, self._geo_prog, self._vbo,
                               self._ubo, *self._textures]
        self._sem_draws = None if self.scene.semantic is None else self._build_semantic(self.scene.semantic)
        self._culled = any(d is not None and d.chunks is not None for d in (self._draws, self._sem_draws))
        self._targets: list = []
        self._make_targets()

    def _cell_for(self, n_triangles: int) -> float | None:
        """The chunk cell of a mesh of this size, or None to draw it whole."""
        big = self._chunk_triangles is not None and n_triangles > self._chunk_triangles
        return self._chunk_cell if big else None

    def _build_semantic(self, semantic: SemanticMesh) -> _DrawList:
        """Upload the semantic mesh and its id textures; the draws of the instance pass."""
        ctx, mesh = self._ctx, expand_semantic(semantic, self._cell_for(len(semantic.faces)))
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
        return _DrawList([(None if t < 0 else ids[t], first, count) for t, first, count in mesh.draws],
                         mesh.chunks)

    def _semantic_pass(self, out: np.ndarray, planes: np.ndarray | None) -> None:
        """Draw the semantic mesh alone into the id buffer (its own cleared z-buffer) and read it into ``out``."""
        target = self._clear_instance
        target.clear(depth=1.0)
        target.use()
        for tex, first, count in self._sem_draws.textured(planes):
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
        uniforms, view_proj = self._frame_uniforms(poses)
        self._ctx.enable_only(moderngl.DEPTH_TEST)
        self._ubo.bind_to_uniform_block(0)
        bg, max_depth = BACKGROUND_RGB, self.spec.max_depth
        sem_pass = with_sem and self._sem_draws is not None
        main_pass = with_rgb or with_depth or not sem_pass
        for i in range(n):
            self._ubo.write(uniforms[i])
            planes = frustum_planes(view_proj[i]) if self._culled else None
            if main_pass:
                if with_rgb:
                    self._clear_color.clear(*bg, 1.0)
                self._clear_depth.clear(max_depth)
                self._clear_instance.clear(depth=1.0)
                fbo.use()
                if with_rgb:
                    for tex, first, count in self._draws.textured(planes):
                        tex.use(0)
                        vao.render(moderngl.TRIANGLES, vertices=count, first=first)
                    fbo.read_into(frame.rgb[i], components=3, attachment=0)
                else:
                    for first, count in self._draws.spans(planes):
                        vao.render(moderngl.TRIANGLES, vertices=count, first=first)
                if with_depth:
                    fbo.read_into(frame.depth[i], components=1, attachment=depth_at, dtype="f4")
                if with_sem and not sem_pass:
                    fbo.read_into(frame.instance[i], components=1, attachment=inst_at, dtype="i4")
            if sem_pass:
                self._semantic_pass(frame.instance[i], planes)
        if with_sem:
            # Ids come from the scene's faces or id textures, which `Scene.validate` checked against the table;
            # "clip" skips numpy's bounds copy.
            np.take(self._lut, frame.instance, out=frame.category, mode="clip")
        return frame

    def drawn_fraction(self, pose: Pose) -> float:
        """Fraction of the scene's triangles (RGB and semantic meshes together) that a frame of all outputs
        from ``pose`` draws: 1.0 unless a mesh is chunked."""
        self._ensure_live()
        planes = frustum_planes(self._frame_uniforms([pose])[1][0])
        lists = [d for d in (self._draws, self._sem_draws) if d is not None]
        total = sum(d.n_vertices for d in lists)
        return sum(d.drawn(planes) for d in lists) / total if total else 1.0

    def _frame_uniforms(self, poses: Sequence[Pose]) -> tuple[np.ndarray, np.ndarray]:
        """Per-pose contents of the std140 ``Frame`` block (view-projection, view-z row, eye position), and
        the float64 view-projection matrices (N, 4, 4) for culling."""
        data = np.zeros((len(poses), _UBO_FLOATS), np.float32)
        view_proj = np.empty((len(poses), 4, 4))
        for i, pose in enumerate(poses):
            view = view_matrix(pose, self.spec).astype(np.float64)
            view_proj[i] = self._proj @ view
            data[i, :16] = view_proj[i].T.reshape(-1)  # GLSL reads matrices column by column
            data[i, 16:20] = view[2]
            data[i, 20:23] = camera_position(pose, self.spec)
        return data, view_proj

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
        self._targets, self._scene_objects, self._textures = [], [], []
        self._draws, self._sem_draws = _DrawList([], None), None

    def __enter__(self) -> Renderer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
