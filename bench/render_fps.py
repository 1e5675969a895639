"""Frames per second of `Renderer.render_batch` beside a bare moderngl loop drawing the same triangles.

Both produce RGB + z-depth + instance ids with read-back (the renderer also maps ids to categories) for the
same random poses inside the scene's rooms; the bare loop is one draw with one texture and a minimal shader,
set up before timing, with no ego2map code in its timed loop. Prints one JSON object.

One-core figures: ``python bench/render_fps.py --threads 1`` (sets ``LP_NUM_THREADS=1`` for Mesa's llvmpipe
before moderngl is imported); without ``--threads`` llvmpipe uses every core.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time

BARE_VERTEX = """
#version 330
uniform mat4 u_mvp;
uniform vec4 u_view_z;
in vec3 in_pos;
in vec2 in_uv;
in int in_instance;
out vec2 v_uv;
out float v_depth;
flat out int v_instance;
void main() {
    gl_Position = u_mvp * vec4(in_pos, 1.0);
    v_depth = -dot(u_view_z, vec4(in_pos, 1.0));
    v_uv = in_uv;
    v_instance = in_instance;
}
"""

BARE_FRAGMENT = """
#version 330
uniform sampler2D u_texture;
in vec2 v_uv;
in float v_depth;
flat in int v_instance;
layout(location = 0) out vec4 f_color;
layout(location = 1) out float f_depth;
layout(location = 2) out int f_instance;
void main() {
    f_color = texture(u_texture, v_uv);
    f_depth = v_depth;
    f_instance = v_instance;
}
"""


def parse_args() -> argparse.Namespace:
    """Command-line flags."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scene", help="a saved scene folder (default: procedural house, seed 0)")
    p.add_argument("--frames", type=int, default=600, help="poses per timed round")
    p.add_argument("--width", type=int, default=320)
    p.add_argument("--height", type=int, default=320)
    p.add_argument("--batch", type=int, default=32, help="poses per render_batch call")
    p.add_argument("--rounds", type=int, default=3, help="alternating timed rounds; the best of each is kept")
    p.add_argument("--threads", type=int, help="llvmpipe threads (sets LP_NUM_THREADS); default: every core")
    p.add_argument("--seed", type=int, default=0, help="seed of the random poses")
    return p.parse_args()


def main() -> None:
    """Run both loops and print the JSON summary."""
    args = parse_args()
    if args.threads is not None:
        os.environ["LP_NUM_THREADS"] = str(args.threads)
    # Mesa reads LP_NUM_THREADS when the first context is created, so GL code is imported only now.
    import moderngl
    import numpy as np

    from ego2map.scenes.scene import load_scene
    from ego2map.sim.camera import CameraSpec, projection_matrix, view_matrix
    from ego2map.sim.renderer import (
        CLIP_FAR,
        CLIP_NEAR,
        TEXTURE_FILTER,
        Frame,
        Renderer,
        expand_scene,
        gl_context,
    )

    if args.scene:
        scene, scene_name = load_scene(args.scene), args.scene
    else:
        from ego2map.scenes.procedural import generate_house

        scene, scene_name = generate_house(seed=0), "procedural house seed 0"
    spec = CameraSpec(width=args.width, height=args.height, hfov=math.radians(90))
    poses = random_poses(scene, args.frames, np.random.default_rng(args.seed))
    batches = [poses[i:i + args.batch] for i in range(0, len(poses), args.batch)]
    h, w, b = spec.height, spec.width, args.batch

    renderer = Renderer(scene, spec)
    out = Frame(rgb=np.empty((b, h, w, 3), np.uint8), depth=np.empty((b, h, w), np.float32),
                instance=np.empty((b, h, w), np.int32), category=np.empty((b, h, w), np.int32))
    geo_out = Frame(depth=out.depth, instance=out.instance, category=out.category)

    def run_renderer() -> None:
        for batch in batches:
            renderer.render_batch(batch, out=out[:len(batch)])

    def run_renderer_geometry() -> None:
        for batch in batches:
            renderer.render_batch(batch, ("depth", "semantic"), out=geo_out[:len(batch)])

    # The bare loop: same context, same expanded vertex records, all set up before timing.
    ctx = gl_context()
    mesh = expand_scene(scene)
    prog = ctx.program(vertex_shader=BARE_VERTEX, fragment_shader=BARE_FRAGMENT)
    vbo = ctx.buffer(mesh.vertices.tobytes())
    vao = ctx.vertex_array(prog, [(vbo, "3f 12x 2f 12x 1i", "in_pos", "in_uv", "in_instance")])
    image = mesh.textures[0]
    texture = ctx.texture((image.shape[1], image.shape[0]), 3, image.tobytes())
    texture.build_mipmaps()
    texture.filter = TEXTURE_FILTER
    size = (w, h)
    fbo = ctx.framebuffer([ctx.renderbuffer(size, 4), ctx.renderbuffer(size, 1, dtype="f4"),
                           ctx.renderbuffer(size, 1, dtype="i4")], ctx.depth_renderbuffer(size))
    proj = projection_matrix(spec, CLIP_NEAR, CLIP_FAR).astype(np.float64)
    views = [view_matrix(p, spec).astype(np.float64) for p in poses]
    mvps = [np.ascontiguousarray((proj @ v).T, np.float32).tobytes() for v in views]
    view_zs = [v[2].astype(np.float32).tobytes() for v in views]
    rgb, depth, inst = (np.empty((b, h, w, 3), np.uint8), np.empty((b, h, w), np.float32),
                        np.empty((b, h, w), np.int32))
    u_mvp, u_view_z, n_vertices = prog["u_mvp"], prog["u_view_z"], len(mesh.vertices)

    def run_bare() -> None:
        ctx.enable_only(moderngl.DEPTH_TEST)
        texture.use(0)
        fbo.use()
        for i in range(len(mvps)):
            u_mvp.write(mvps[i])
            u_view_z.write(view_zs[i])
            fbo.clear()
            vao.render(moderngl.TRIANGLES, vertices=n_vertices)
            j = i % b
            fbo.read_into(rgb[j], components=3, attachment=0)
            fbo.read_into(depth[j], components=1, attachment=1, dtype="f4")
            fbo.read_into(inst[j], components=1, attachment=2, dtype="i4")

    loops = {"renderer": run_renderer, "bare": run_bare, "renderer_depth_semantic": run_renderer_geometry}
    for fn in loops.values():  # warm-up: shader compilation and first-touch of the output pages
        fn()
    best = dict.fromkeys(loops, 0.0)
    for _ in range(args.rounds):
        for name, fn in loops.items():
            t0 = time.perf_counter()
            fn()
            best[name] = max(best[name], len(poses) / (time.perf_counter() - t0))
    print(json.dumps({
        "scene": scene_name,
        "triangles": len(scene.faces),
        "textures_drawn": len(mesh.draws),
        "width": w, "height": h, "hfov_deg": 90, "frames": len(poses), "batch": b, "rounds": args.rounds,
        "lp_num_threads": os.environ.get("LP_NUM_THREADS", "default"),
        "gl_renderer": ctx.info["GL_RENDERER"],
        "renderer_fps": round(best["renderer"], 1),
        "bare_moderngl_fps": round(best["bare"], 1),
        "ratio": round(best["renderer"] / best["bare"], 3),
        "renderer_depth_semantic_fps": round(best["renderer_depth_semantic"], 1),
    }))


def random_poses(scene, n: int, rng) -> list:
    """``n`` poses at uniform positions in the scene's rooms (its bounds if it has none), uniform headings."""
    import numpy as np

    from ego2map.sim.camera import Pose

    poses = []
    lo, hi = scene.bounds()
    for _ in range(n):
        if scene.regions:
            region = scene.regions[int(rng.integers(len(scene.regions)))]
            xmin, zmin, xmax, zmax = region.bounds
            floor = region.floor_height
        else:
            xmin, zmin, xmax, zmax, floor = lo[0], lo[2], hi[0], hi[2], lo[1]
        x, z = rng.uniform(xmin, xmax), rng.uniform(zmin, zmax)
        poses.append(Pose((float(x), float(floor), float(z)), float(rng.uniform(-np.pi, np.pi))))
    return poses


if __name__ == "__main__":
    main()
