"""Child process of the headless renderer: draws prepared frames with open3d's legacy Visualizer.

Run by :func:`meshlab_motion.vis.render.render_meshes`, never imported by the package::

    python -m meshlab_motion.vis.render_worker JOB.npz OUT.npy [--start K] [--depth DEPTH.npy]

``JOB.npz`` holds ``vertices (F, V, 3) float32``, ``faces (M, 3) int32``, ``colors (F, V, 3) float32``
in ``[0, 1]``, ``extrinsic (4, 4)``, ``intrinsic (3, 3)``, ``size (2,) int`` (width, height),
``light (1,) bool`` and ``background (3,)``. ``OUT.npy`` is a ``(F, H, W, 3) uint8`` array the parent
created (opened here as a memory map). Frames ``K..F-1`` are drawn in order; after each one is in
``OUT.npy`` the worker prints ``frame <i>`` on stdout and flushes, which is the parent's progress and
watchdog signal. With ``--depth``, each frame's depth buffer (distance along the view axis, 0 for the
background) goes into ``DEPTH.npy`` ``(F, H, W) float32`` first. The first line is ``ready`` once the
window exists. Exit status 3 means the window or the camera could not be set up (reason on stderr).

Fault injection for the watchdog's tests: the environment variable ``MESHLAB_MOTION_RENDER_FAULT`` set
to ``stall:K`` makes the worker hang before drawing frame ``K`` (0-based), ``crash:K`` makes it exit
with status 1 there.

Why this design (measured on open3d 0.20 with Mesa's software drivers): the new ``OffscreenRenderer``
stalled after the first frame once the geometry changed and after pymeshlab ran in the same process;
the legacy ``Visualizer`` under Xvfb did not, and a separate process can always be killed.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

FAULT_ENV = "MESHLAB_MOTION_RENDER_FAULT"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m meshlab_motion.vis.render_worker")
    parser.add_argument("job")
    parser.add_argument("out")
    parser.add_argument("--start", type=int, default=0)
    parser.add_argument("--depth", default=None, help="(F, H, W) float32 .npy for the depth buffers")
    args = parser.parse_args(argv)

    job = np.load(args.job)
    vertices = job["vertices"]
    faces = job["faces"]
    colors = job["colors"]
    width, height = (int(x) for x in job["size"])
    out = np.load(args.out, mmap_mode="r+")
    depth = np.load(args.depth, mmap_mode="r+") if args.depth else None

    import open3d as o3d

    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    vis = o3d.visualization.Visualizer()
    if not vis.create_window(window_name="meshlab-motion render", width=width, height=height, visible=False):
        print("open3d could not create a window (is the X display usable?)", file=sys.stderr)
        return 3
    # Always set up with frame 0 (not the resume frame): the legacy renderer places its lights from the
    # bounding box of the geometry first added, so a resumed run then draws the same pixels.
    mesh = o3d.geometry.TriangleMesh(
        o3d.utility.Vector3dVector(vertices[0].astype(np.float64)),
        o3d.utility.Vector3iVector(faces.astype(np.int32)),
    )
    mesh.vertex_colors = o3d.utility.Vector3dVector(colors[0].astype(np.float64))
    mesh.compute_vertex_normals()
    vis.add_geometry(mesh)
    opt = vis.get_render_option()
    opt.light_on = bool(job["light"][0])
    opt.background_color = np.asarray(job["background"], dtype=np.float64)
    opt.mesh_show_back_face = True

    params = o3d.camera.PinholeCameraParameters()
    params.extrinsic = np.asarray(job["extrinsic"], dtype=np.float64)
    intr = np.asarray(job["intrinsic"], dtype=np.float64)
    params.intrinsic = o3d.camera.PinholeCameraIntrinsic(
        width, height, intr[0, 0], intr[1, 1], intr[0, 2], intr[1, 2]
    )
    if not vis.get_view_control().convert_from_pinhole_camera_parameters(params, allow_arbitrary=True):
        print("open3d refused the camera parameters", file=sys.stderr)
        vis.destroy_window()
        return 3
    print("ready", flush=True)

    fault, _, at = os.environ.get(FAULT_ENV, "").partition(":")
    fault_at = int(at) if fault in ("stall", "crash") and at.isdigit() else -1
    for i in range(args.start, vertices.shape[0]):
        if i == fault_at:
            if fault == "crash":
                print(f"injected crash at frame {i}", file=sys.stderr, flush=True)
                return 1
            while True:  # injected stall: only the parent's watchdog ends this
                time.sleep(60)
        mesh.vertices = o3d.utility.Vector3dVector(vertices[i].astype(np.float64))
        mesh.vertex_colors = o3d.utility.Vector3dVector(colors[i].astype(np.float64))
        mesh.compute_vertex_normals()
        vis.update_geometry(mesh)
        # One draw per frame: the capture renders the new state (and clears the redraw flag), then
        # the window's events are processed.
        img = np.asarray(vis.capture_screen_float_buffer(do_render=True))
        if depth is not None:  # distance along the view axis (its own draw: a read without one is wrong)
            depth[i] = np.asarray(vis.capture_depth_float_buffer(do_render=True), dtype=np.float32)
        vis.poll_events()
        out[i] = np.rint(np.clip(img, 0.0, 1.0) * 255.0).astype(np.uint8)
        print(f"frame {i}", flush=True)
    out.flush()
    if depth is not None:
        depth.flush()
    vis.destroy_window()
    return 0


if __name__ == "__main__":
    sys.exit(main())
