"""The 3D picture of an isoneedle run: `python3 -m isoneedle.view RUN_DIR [--frame K] [--gif]`, and
of several runs side by side: `python3 -m isoneedle.view RUN_DIR... --out PNG [--labels A,B,...]`.

Reads the run's VTU frames (RUN_DIR/vtu/run.pvd, written by `isoneedle run --vtu`) and writes
RUN_DIR/view.png: on the left the organ's surface coloured by von Mises stress, the needle, the
planned path, the target and the coupling points coloured by the force on them, in 3D; on the
right the same seen across the needle's bending plane, with the tetrahedra near that plane
coloured by stress. With --gif, RUN_DIR/view.gif animates the frames (needs Pillow).
Also `isoneedle view RUN_DIR`, and `isoneedle run --vtu` writes view.png (docs/outputs.md).
Needs matplotlib, numpy and meshio (Debian: python3-matplotlib python3-numpy python3-meshio); no
part of the compiled extension.
"""
import argparse
import os
import sys
import xml.etree.ElementTree as ET

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import meshio  # noqa: E402
import numpy as np  # noqa: E402
from mpl_toolkits.mplot3d.art3d import Poly3DCollection  # noqa: E402,F401  (registers the 3d projection)

NEEDLE_COLOUR = "#000000"
NEEDLE_WIDTH = 3.0


class ViewError(Exception):
    """A run folder the picture cannot be made from (the message names the file)."""


def read_collection(run_dir):
    """The frames of RUN_DIR/vtu/run.pvd as a list of (time, {series name: file path})."""
    pvd = os.path.join(run_dir, "vtu", "run.pvd")
    if not os.path.isfile(pvd):
        raise ViewError("%s: no such file (run with --vtu, or output.vtu = true, to write frames)" % pvd)
    try:
        root = ET.parse(pvd).getroot()
    except ET.ParseError as e:
        raise ViewError("%s: not a VTK collection (%s)" % (pvd, e)) from None
    frames = {}
    base = os.path.realpath(os.path.join(run_dir, "vtu"))
    for d in root.iter("DataSet"):
        name, file = d.get("name"), d.get("file")
        try:
            time = float(d.get("timestep"))
        except (TypeError, ValueError):
            raise ViewError("%s: a DataSet without a numeric timestep" % pvd) from None
        if not name or not file:
            raise ViewError("%s: a DataSet without name or file (written by an older isoneedle?)" % pvd)
        path = os.path.realpath(os.path.join(base, file))
        if os.path.commonpath([base, path]) != base:  # the collection never makes us read elsewhere
            raise ViewError("%s: frame file %r is outside %s" % (pvd, file, base))
        frames.setdefault(time, {})[name] = path
    if not frames:
        raise ViewError("%s: the collection lists no frame" % pvd)
    return sorted(frames.items())


def boundary_faces(tetrahedra):
    """Faces (as vertex triples) that belong to one tetrahedron only, and that tetrahedron."""
    faces = np.concatenate([tetrahedra[:, [0, 1, 2]], tetrahedra[:, [0, 1, 3]], tetrahedra[:, [0, 2, 3]],
                            tetrahedra[:, [1, 2, 3]]])
    owner = np.tile(np.arange(len(tetrahedra)), 4)
    key = np.sort(faces, axis=1)
    _, index, counts = np.unique(key, axis=0, return_index=True, return_counts=True)
    once = index[counts == 1]
    return faces[once], owner[once]


def load_frame(files):
    """The meshes of one frame: {'tissues': [...], 'skin', 'needle', 'path', 'markers'}."""
    frame = {"tissues": []}
    for name, path in files.items():
        try:
            mesh = meshio.read(path)
        except Exception as e:  # meshio raises many kinds; name the file
            raise ViewError("%s: cannot read the frame (%s)" % (path, e)) from None
        if name in ("needle", "path", "markers", "skin"):
            frame[name] = mesh
        else:
            frame["tissues"].append((name, mesh))
    if "needle" not in frame:
        raise ViewError("the frame %s has no needle" % sorted(files.values())[0])
    return frame


def cells(mesh, kind):
    return np.concatenate([c.data for c in mesh.cells if c.type == kind]) if any(
        c.type == kind for c in mesh.cells) else np.zeros((0, 0), dtype=int)


def cell_values(mesh, name, kind):
    for block, c in zip(mesh.cell_data.get(name, []), mesh.cells):
        if c.type == kind:
            return np.asarray(block).ravel()
    return None


def region_of_interest(frame):
    """Centre and half-width (m) of a cube around the needle, the path and the target."""
    pts = [frame["needle"].points]
    for name in ("path", "markers"):
        if name in frame:
            pts.append(frame[name].points)
    pts = np.concatenate(pts)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    centre = 0.5 * (lo + hi)
    half = max(0.6 * float(np.max(hi - lo)), 0.02)
    return centre, half


def bending_frame(needle, path=None):
    """Origin and unit vectors (axis, bend, normal) of the side view: the planned path's chord (the
    needle's base to tip without a path), the direction of the needle's largest deviation from it
    (the bend), and their normal."""
    origin, end = (path[0], path[-1]) if path is not None and len(path) > 1 else (needle[0], needle[-1])
    axis = (end - origin) / max(np.linalg.norm(end - origin), 1e-12)
    p = needle - origin
    lateral = p - np.outer(p @ axis, axis)
    k = int(np.argmax(np.linalg.norm(lateral, axis=1)))
    bend = lateral[k]
    if np.linalg.norm(bend) < 1e-9:  # straight: any direction across the axis
        bend = np.cross(axis, [1.0, 0.0, 0.0] if abs(axis[0]) < 0.9 else [0.0, 1.0, 0.0])
    bend = bend / np.linalg.norm(bend)
    return origin, axis, bend, np.cross(axis, bend)


def draw_3d(ax, frame, centre, half, stress_norm):
    for _, mesh in frame["tissues"]:
        tets = cells(mesh, "tetra")
        if tets.size == 0:
            continue
        faces, owner = boundary_faces(tets)
        stress = cell_values(mesh, "von_mises", "tetra")
        tri = mesh.points[faces]
        inside = np.all(np.abs(tri.mean(axis=1) - centre) < 1.5 * half, axis=1)
        colours = plt.cm.viridis(stress_norm(stress[owner][inside])) if stress is not None else "0.7"
        ax.add_collection3d(Poly3DCollection(tri[inside], facecolors=colours, edgecolors="none", alpha=0.25))
    if "skin" in frame:
        tri = frame["skin"].points[cells(frame["skin"], "triangle")]
        inside = np.all(np.abs(tri.mean(axis=1) - centre) < 1.5 * half, axis=1)
        ax.add_collection3d(Poly3DCollection(tri[inside], facecolors="#e0b090", edgecolors="none", alpha=0.15))
    n = frame["needle"].points
    ax.plot(n[:, 0], n[:, 1], n[:, 2], color=NEEDLE_COLOUR, lw=NEEDLE_WIDTH, label="needle")
    if "path" in frame:
        p = frame["path"].points
        ax.plot(p[:, 0], p[:, 1], p[:, 2], "--", color="tab:blue", lw=1.5, label="planned path")
    if "markers" in frame:
        m = frame["markers"]
        ax.scatter(*m.points[0], color="tab:red", marker="*", s=120, label="target")
        if len(m.points) > 1:
            f = np.asarray(m.point_data["force_magnitude"]).ravel()[1:]
            ax.scatter(m.points[1:, 0], m.points[1:, 1], m.points[1:, 2], c=f, cmap="plasma", s=40,
                       edgecolors="k", label="coupling points")
    for set_lim, c in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), centre):
        set_lim(c - half, c + half)
    ax.set_box_aspect((1, 1, 1))
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.legend(loc="upper left", fontsize=7)


def draw_side(ax, frame, stress_norm):
    """The bending plane, seen across: coordinates (bend, axis) from the path's entry point."""
    n = frame["needle"].points
    origin, axis, bend, normal = bending_frame(n, frame["path"].points if "path" in frame else None)

    def project(points):
        d = np.asarray(points) - origin
        return d @ bend, d @ axis

    for _, mesh in frame["tissues"]:
        tets = cells(mesh, "tetra")
        stress = cell_values(mesh, "von_mises", "tetra")
        if tets.size == 0 or stress is None:
            continue
        centroids = mesh.points[tets].mean(axis=1)
        near = np.abs((centroids - origin) @ normal) < 0.005  # a 10 mm slab about the plane
        u, v = project(centroids[near])
        ax.scatter(u, v, c=plt.cm.viridis(stress_norm(stress[near])), s=6, marker="s", linewidths=0)
    u, v = project(n)
    ax.plot(u, v, color=NEEDLE_COLOUR, lw=NEEDLE_WIDTH)
    if "path" in frame:
        u, v = project(frame["path"].points)
        ax.plot(u, v, "--", color="tab:blue", lw=1.5)
    if "markers" in frame:
        m = frame["markers"]
        u, v = project(m.points)
        ax.scatter(u[:1], v[:1], color="tab:red", marker="*", s=120, zorder=5)
        if len(u) > 1:
            f = np.asarray(m.point_data["force_magnitude"]).ravel()[1:]
            ax.scatter(u[1:], v[1:], c=f, cmap="plasma", s=40, edgecolors="k", zorder=5)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("across the axis, towards the bend (m)")
    ax.set_ylabel("depth along the planned path (m)")
    ax.invert_yaxis()


def render(run_dir, frame_index=-1, path=None, dpi=110):
    """Writes the picture of frame `frame_index` (default: the last) to `path` (default
    RUN_DIR/view.png). Returns (path, needle_pixels): the needle nodes' positions in the image's
    pixels of the 3D panel, (column, row) from the top left, for checks."""
    frames = read_collection(run_dir)
    if not -len(frames) <= frame_index < len(frames):
        raise ViewError("frame %d: the run has %d frames (0 to %d)" % (frame_index, len(frames), len(frames) - 1))
    time, files = frames[frame_index]
    frame = load_frame(files)
    stresses = [cell_values(m, "von_mises", "tetra") for _, m in frame["tissues"]]
    stresses = np.concatenate([s for s in stresses if s is not None] or [np.zeros(1)])
    stress_norm = plt.Normalize(float(np.min(stresses)), float(max(np.max(stresses), np.min(stresses) + 1e-9)))
    centre, half = region_of_interest(frame)
    fig = plt.figure(figsize=(11, 5.2))
    ax3 = fig.add_subplot(1, 2, 1, projection="3d")
    draw_3d(ax3, frame, centre, half, stress_norm)
    ax2 = fig.add_subplot(1, 2, 2)
    draw_side(ax2, frame, stress_norm)
    bar = fig.colorbar(plt.cm.ScalarMappable(norm=stress_norm, cmap="viridis"), ax=ax2, fraction=0.04)
    bar.set_label("von Mises (Pa)")
    fig.suptitle("%s  t = %.2f s" % (os.path.basename(os.path.normpath(run_dir)), time))
    fig.tight_layout()
    path = path or os.path.join(run_dir, "view.png")
    fig.canvas.draw()
    # Needle nodes in display pixels (origin bottom left) -> image pixels (origin top left).
    from mpl_toolkits.mplot3d import proj3d

    n = frame["needle"].points
    x2, y2, _ = proj3d.proj_transform(n[:, 0], n[:, 1], n[:, 2], ax3.get_proj())
    display = ax3.transData.transform(np.column_stack([x2, y2]))
    scale = dpi / fig.dpi
    height = fig.get_figheight() * dpi
    pixels = np.column_stack([display[:, 0] * scale, height - display[:, 1] * scale])
    tmp = path + ".tmp.png"
    fig.savefig(tmp, dpi=dpi)
    plt.close(fig)
    os.replace(tmp, path)
    return path, pixels


def compare(run_dirs, path, labels=None, dpi=100):
    """One 3D panel per run (its last frame), side by side, on one stress scale: e.g. one trial of
    every method of a study. Returns `path`."""
    labels = labels or [os.path.basename(os.path.normpath(d)) for d in run_dirs]
    if len(labels) != len(run_dirs):
        raise ViewError("%d labels for %d runs" % (len(labels), len(run_dirs)))
    frames = [load_frame(read_collection(d)[-1][1]) for d in run_dirs]
    stresses = np.concatenate([cell_values(m, "von_mises", "tetra") for f in frames for _, m in f["tissues"]
                               if cell_values(m, "von_mises", "tetra") is not None] or [np.zeros(1)])
    stress_norm = plt.Normalize(float(np.min(stresses)), float(max(np.max(stresses), np.min(stresses) + 1e-9)))
    # One region for all panels: the union of each run's, so that the needles compare.
    regions = [region_of_interest(f) for f in frames]
    lo = np.min([c - h for c, h in regions], axis=0)
    hi = np.max([c + h for c, h in regions], axis=0)
    centre, half = 0.5 * (lo + hi), 0.5 * float(np.max(hi - lo))
    fig = plt.figure(figsize=(4.6 * len(frames), 5))
    for k, (frame, label) in enumerate(zip(frames, labels)):
        ax = fig.add_subplot(1, len(frames), k + 1, projection="3d")
        draw_3d(ax, frame, centre, half, stress_norm)
        ax.set_title(label)
    fig.colorbar(plt.cm.ScalarMappable(norm=stress_norm, cmap="viridis"), ax=fig.axes, fraction=0.02,
                 label="von Mises (Pa)")
    tmp = path + ".tmp.png"
    fig.savefig(tmp, dpi=dpi)
    plt.close(fig)
    os.replace(tmp, path)
    return path


def animate(run_dir, path=None, max_frames=40, dpi=70):
    """RUN_DIR/view.gif: the frames (at most `max_frames`, evenly spaced) as an animation."""
    try:
        from PIL import Image
    except ImportError:
        raise ViewError("--gif needs Pillow (Debian: python3-pil)") from None
    frames = read_collection(run_dir)
    picks = sorted(set(np.linspace(0, len(frames) - 1, min(max_frames, len(frames))).round().astype(int)))
    images = []
    tmp = os.path.join(run_dir, "view.gif.frame.png")
    for k in picks:
        render(run_dir, int(k), tmp, dpi=dpi)
        with Image.open(tmp) as im:
            images.append(im.convert("P", palette=Image.ADAPTIVE))
    os.remove(tmp)
    path = path or os.path.join(run_dir, "view.gif")
    images[0].save(path + ".tmp.gif", save_all=True, append_images=images[1:], duration=150, loop=0)
    os.replace(path + ".tmp.gif", path)
    return path


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python3 -m isoneedle.view", description=__doc__.split("\n\n")[0])
    parser.add_argument("run_dir", nargs="+", help="the output folder of `isoneedle run --vtu` (several: side by side)")
    parser.add_argument("--frame", type=int, default=-1, help="frame index (default: the last; negative from the end)")
    parser.add_argument("--gif", action="store_true", help="also write view.gif, every frame (at most 40)")
    parser.add_argument("--out", help="the PNG of the runs' last frames side by side (needed with several runs)")
    parser.add_argument("--labels", help="with --out: the panels' titles, comma-separated")
    args = parser.parse_args(argv)
    try:
        if args.out or len(args.run_dir) > 1:
            if not args.out:
                raise ViewError("several runs need --out PNG")
            print(compare(args.run_dir, args.out, args.labels.split(",") if args.labels else None))
            return 0
        print(render(args.run_dir[0], args.frame)[0])
        if args.gif:
            print(animate(args.run_dir[0]))
    except (ViewError, OSError) as e:
        print("error: %s" % e, file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
