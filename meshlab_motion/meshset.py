"""pymeshlab ``MeshSet`` in and out: an animation is a MeshSet whose layers are its frames.

``animation_from_meshset(ms)``
    Layers in order are frames. Every layer must have the vertex count and the triangles of the first
    one (checked exactly, as for frame files: the layers become a ``load.RawSequence`` finished by
    ``load.finish_sequence``, so capping, finiteness and cleaning are the file path's). Polygons come
    from the first layer's ``polygonal_face_list()`` (MeshLab keeps polygons as triangles with faux
    edges); per-vertex or per-wedge UVs and non-default vertex colours of the first layer are kept.
``meshset_from_animation(anim, positions, field=...)``
    One layer per frame, named after the frame (``"0001"`` for ``0001.obj``), in the input's vertex
    order and polygons (MeshLab stores polygons as faux-edge triangles and writes them back as
    polygons; a polygon mesh whose UVs have seams is given as fan triangles with wedge UVs). With a
    ``field`` — an ``(F, N)`` value per cleaned vertex and frame, e.g. ``fields.vertex_fields(...)
    ["error"]`` — every layer's vertex quality is the field (restored to the input's vertices) and its
    colours come from MeshLab's own *Colorize by vertex Quality* filter
    (``compute_color_from_scalar_per_vertex``) with one fixed scale for the whole sequence, so colours
    compare across frames.
``save_project(ms, path)``
    Writes every layer as a PLY (quality and colours) beside a MeshLab project ``.mlp`` that opens the
    sequence, all-or-nothing (pymeshlab's own ``save_project`` writes empty file names for meshes that
    were never saved).

pymeshlab pitfalls handled here: quality is passed to the ``Mesh`` constructor (custom attributes added
to a mesh before ``MeshSet.add_mesh`` crashed the process), and the working directory is restored after
every pymeshlab call that may change it.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path

import numpy as np

from .errors import ParameterError, SequenceError
from .exchange.atomic import AtomicFiles
from .exchange.load import RawSequence, finish_sequence
from .exchange.outputs import check_outputs
from .extras import require
from .fields import FieldScale, field_scale
from .sequence import Animation, Surface, restore_input_field, restore_input_order

__all__ = ["animation_from_meshset", "hausdorff_per_frame", "meshset_from_animation", "save_project"]

#: MeshLab colour map used by :func:`meshset_from_animation` for each kind of field scale.
MESHLAB_COLORMAP = {"sequential": "Turbo", "diverging": "Turbo", "categorical": "RGB"}


@contextlib.contextmanager
def _keep_cwd():
    """pymeshlab changes the working directory while loading; put it back."""
    cwd = os.getcwd()
    try:
        yield
    finally:
        if os.getcwd() != cwd:
            os.chdir(cwd)


def _layer_name(i: int, label: str, used: set) -> str:
    base = str(label or "").strip() or f"layer_{i + 1:04d}"
    name = base if base.lower().endswith((".obj", ".ply", ".off")) else f"{base}.obj"
    if name in used or os.path.basename(name) != name:
        name = f"layer_{i + 1:04d}.obj"
    used.add(name)
    return name


def animation_from_meshset(
    ms, *, names=None, clean: bool = True, max_vertices: int | None = None
) -> Animation:
    """The animation whose frames are the layers of a ``pymeshlab.MeshSet``, in layer order.

    Parameters
    ----------
    ms : pymeshlab.MeshSet
        At least one layer; every layer with the vertex count and triangles of the first.
    names : sequence of str, optional
        Frame names (default: the layer labels, ``"<label>.obj"``).
    clean : bool
        Clean as ``load_sequence`` does (merge vertices equal in every frame, drop degenerate and
        duplicate faces, unreferenced vertices).
    max_vertices : int, optional
        Keep the first ``max_vertices`` vertices (``load.cap_vertices``).

    Returns
    -------
    Animation
        ``frames (F, N, 3)``; ``surface`` holds the first layer's polygons (input vertex indices).

    Raises
    ------
    SequenceError
        One line naming the layer (1-based, and its label) that differs from layer 1.
    """
    n_layers = int(ms.mesh_number())
    if n_layers < 1:
        raise SequenceError("the MeshSet has no layer")
    with _keep_cwd():
        ids = _layer_ids(ms)
        labels, frames, tri0 = [], None, None
        current = ms.current_mesh_id()
        try:
            for k, mid in enumerate(ids):
                m = ms.mesh(mid)
                labels.append(m.label())
                v = np.asarray(m.vertex_matrix(), dtype=np.float64)
                f = np.asarray(m.face_matrix(), dtype=np.int64).reshape(-1, 3)
                where = f"layer {k + 1} ({labels[-1]})"
                if k == 0:
                    if v.shape[0] == 0 or f.shape[0] == 0:
                        raise SequenceError(f"{where}: no {'vertices' if v.shape[0] == 0 else 'faces'}")
                    frames = np.empty((n_layers, v.shape[0], 3))
                    tri0 = f
                    first = m
                elif v.shape[0] != frames.shape[1]:
                    raise SequenceError(
                        f"{where}: connectivity differs from layer 1 ({labels[0]}): "
                        f"{v.shape[0]} vertices vs {frames.shape[1]}"
                    )
                elif f.shape != tri0.shape:
                    raise SequenceError(
                        f"{where}: connectivity differs from layer 1 ({labels[0]}): {f.shape[0]} faces vs "
                        f"{tri0.shape[0]}"
                    )
                elif not np.array_equal(f, tri0):
                    i = int(np.flatnonzero((f != tri0).any(axis=1))[0])
                    got, exp = (", ".join(str(x + 1) for x in a[i]) for a in (f, tri0))
                    raise SequenceError(
                        f"{where}: connectivity differs from layer 1 ({labels[0]}): face {i + 1} is "
                        f"({got}), expected ({exp})"
                    )
                frames[k] = v
            surface = _surface_of(first, tri0)
        finally:
            if ms.mesh_id_exists(current):
                ms.set_current_mesh(current)
    if names is None:
        used: set = set()
        names = [_layer_name(i, lab, used) for i, lab in enumerate(labels)]
    elif len(names) != n_layers:
        raise ParameterError(f"{len(names)} names for {n_layers} layers")
    raw = RawSequence(frames, surface, tuple(str(n) for n in names), tuple(range(1, n_layers + 1)))
    return finish_sequence(raw, max_vertices=max_vertices, clean=clean)


def _layer_ids(ms) -> list[int]:
    """Ids of the MeshSet's layers in layer order."""
    ids, mid = [], 0
    while len(ids) < ms.mesh_number() and mid < 10 * ms.mesh_number() + 100:
        if ms.mesh_id_exists(mid):
            ids.append(mid)
        mid += 1
    return ids


def _surface_of(m, triangles: np.ndarray) -> Surface:
    """The polygons, UVs and colours of one pymeshlab mesh."""
    polys = m.polygonal_face_list()
    sizes = np.fromiter((len(p) for p in polys), dtype=np.int64, count=len(polys))
    if int(sizes.sum()) == triangles.size and (sizes == 3).all():
        corners = triangles.reshape(-1)  # a triangle mesh: keep MeshLab's face order exactly
        sizes = np.full(triangles.shape[0], 3, dtype=np.int64)
        is_tri = True
    else:
        corners = np.concatenate([np.asarray(p, dtype=np.int64) for p in polys])
        is_tri = False
    uv = uv_index = colors = None
    if m.has_vertex_tex_coord():
        uv = np.asarray(m.vertex_tex_coord_matrix(), dtype=np.float64)
        uv_index = corners
    elif m.has_wedge_tex_coord() and is_tri:
        uv = np.asarray(m.wedge_tex_coord_matrix(), dtype=np.float64).reshape(-1, 2)
        uv_index = np.arange(uv.shape[0], dtype=np.int64)
    if m.has_vertex_color():
        c = np.asarray(m.vertex_color_matrix(), dtype=np.float64)
        if not np.all(c == 1.0):  # MeshLab's default white is "no colour"
            colors = c if (c[:, 3] != 1.0).any() else c[:, :3]
    return Surface(face_sizes=sizes, face_corners=corners, uv=uv, uv_index=uv_index, colors=colors)


def meshset_from_animation(
    anim: Animation,
    positions=None,
    *,
    field=None,
    scale=None,
    name_layers: bool = True,
    colormap: str | None = None,
    polygons: bool = True,
    layers=None,
):
    """A ``pymeshlab.MeshSet`` with one layer per frame (see the module docstring).

    Parameters
    ----------
    anim : Animation
    positions : (F, N, 3) float array, optional
        Positions of the cleaned vertices to use instead of ``anim.frames`` (a reconstruction).
    field : (F, N) float array, optional
        A value per cleaned vertex and frame: stored as vertex quality and coloured by MeshLab's
        ``compute_color_from_scalar_per_vertex`` with ``scale``.
    scale : fields.FieldScale or (lo, hi), optional
        The fixed colour scale (default: ``fields.field_scale("field", field)``, 0 .. p99.5).
    name_layers : bool
        Name layers after the frames (``"0001"``); otherwise ``"layer_0001"``.
    colormap : str, optional
        MeshLab colour map (``"Turbo"``, ``"Viridis"``, ``"Plasma"``, ``"Cividis"``, ``"RGB"``, ``"RdPu"``);
        default by the scale's kind (:data:`MESHLAB_COLORMAP`).
    polygons : bool
        Give MeshLab the input's polygons (default). pymeshlab's polygon constructor rounds vertex
        coordinates to float32 (about 1e-8 relative); ``False`` gives the fan triangles with exact
        float64 coordinates (a triangle mesh is always given exactly).
    layers : sequence of int, optional
        Only these frames (0-based), in this order (default: every frame).

    Returns
    -------
    pymeshlab.MeshSet
        Layers in frame order, the last one current. Save it with :func:`save_project`.
    """
    pymeshlab = require("pymeshlab", "a MeshLab MeshSet")

    frames = np.asarray(anim.frames if positions is None else positions, dtype=np.float64)
    if frames.shape != anim.frames.shape:
        raise ParameterError(f"positions have shape {frames.shape}, the animation {anim.frames.shape}")
    frames = restore_input_order(frames, anim.cleaning)
    quality = None
    lo = hi = None
    kind = "sequential"
    if field is not None:
        values = np.asarray(field, dtype=np.float64)
        if values.shape != anim.frames.shape[:2]:
            raise ParameterError(f"field has shape {values.shape}, expected {anim.frames.shape[:2]} (F, N)")
        if not np.isfinite(values).all():
            raise ParameterError("field holds non-finite values")
        quality = restore_input_field(values, anim.cleaning)
        if scale is None:
            scale = field_scale("field", values)
        if isinstance(scale, FieldScale):
            lo, hi, kind = float(scale.lo), float(scale.hi), scale.kind
        else:
            try:
                lo, hi = (float(x) for x in scale)
            except (TypeError, ValueError):
                raise ParameterError(f"scale must be a FieldScale or (lo, hi), got {scale!r}") from None
        if not hi > lo:
            raise ParameterError(f"scale needs lo < hi, got {lo} .. {hi}")
    cmap = colormap or MESHLAB_COLORMAP.get(kind, "Turbo")
    surface = anim.polygons
    kwargs, poly_list = _mesh_topology(surface, polygons, frames.shape[1])
    ms = pymeshlab.MeshSet()
    chosen = range(anim.n_frames) if layers is None else [int(k) for k in layers]
    if any(not 0 <= k < anim.n_frames for k in chosen):
        raise ParameterError(f"layers must be frame indices in 0..{anim.n_frames - 1}")
    with _keep_cwd():
        for k in chosen:
            extra = dict(kwargs)
            if quality is not None:
                extra["v_scalar_array"] = quality[k]
            elif surface.colors is not None:
                c = surface.colors
                extra["v_color_matrix"] = c if c.shape[1] == 4 else np.column_stack([c, np.ones(c.shape[0])])
            if poly_list is not None:
                mesh = pymeshlab.Mesh(frames[k], poly_list, **extra)
            else:
                mesh = pymeshlab.Mesh(vertex_matrix=frames[k], **extra)
            stem = Path(str(anim.names[k])).stem if name_layers else f"layer_{k + 1:04d}"
            ms.add_mesh(mesh, stem)
            if quality is not None:
                ms.compute_color_from_scalar_per_vertex(
                    minval=lo, maxval=hi, perc=0.0, zerosym=kind == "diverging", colormap=cmap
                )
    return ms


def _mesh_topology(surface: Surface, polygons: bool, n_vertices: int):
    """``(Mesh keyword arguments, polygon list or None)`` for the pymeshlab constructor."""
    corners = surface.face_corners
    uv_per_vertex = None
    if surface.uv is not None:
        ok = surface.uv_index >= 0
        first = np.full(n_vertices, -1, dtype=np.int64)
        first[corners[ok][::-1]] = surface.uv_index[ok][::-1]
        if ok.all() and np.array_equal(surface.uv[first[corners]], surface.uv[surface.uv_index]):
            uv_per_vertex = surface.uv[np.maximum(first, 0)]
    if not polygons or surface.is_triangles or (surface.uv is not None and uv_per_vertex is None):
        tri, _ = surface.triangles()
        kw = {"face_matrix": tri.astype(np.int32)}
        if uv_per_vertex is not None:
            kw["v_tex_coords_matrix"] = uv_per_vertex
        elif surface.uv is not None:
            from .sequence import fan_triangulate

            uv_tri, _ = fan_triangulate(surface.face_sizes, np.maximum(surface.uv_index, 0))
            kw["w_tex_coords_matrix"] = surface.uv[uv_tri.reshape(-1)]
        return kw, None
    starts = np.cumsum(surface.face_sizes)[:-1]
    polygons = [p.astype(np.uint32) for p in np.split(corners, starts)]
    kw = {}
    if uv_per_vertex is not None:
        kw["v_tex_coords_matrix"] = uv_per_vertex
    return kw, polygons


def save_project(
    ms, path, *, layer_folder: str | None = None, overwrite: bool = False, inputs=None, binary: bool = True
) -> list[Path]:
    """Write every layer of ``ms`` as ``<label>.ply`` (quality, colours) and the MeshLab project ``path``.

    The PLY files go beside the project, or into its sub-folder ``layer_folder``. All-or-nothing
    (``exchange.AtomicFiles``): refuses a project file that exists (unless ``overwrite``) or a folder
    that holds any of ``inputs``. Returns the files written, the project last.
    """
    path = Path(path)
    if path.suffix.lower() != ".mlp":
        raise ParameterError(f"{path}: a MeshLab project name ends in .mlp")
    folder = path.parent if str(path.parent) else Path(".")
    ids = _layer_ids(ms)
    labels = [ms.mesh(i).label() or f"layer_{k + 1:04d}" for k, i in enumerate(ids)]
    if len(set(labels)) != len(labels):
        raise ParameterError("layer labels must be unique to name their files")
    current = ms.current_mesh_id()
    sub = "" if not layer_folder else str(layer_folder).strip("/") + "/"
    if sub and (os.path.isabs(str(layer_folder)) or ".." in Path(sub).parts):
        raise ParameterError(f"layer_folder must be a relative sub-folder name, got {layer_folder!r}")
    check_outputs([path], inputs=inputs or (), overwrite=overwrite)
    # the layers (beside it or in layer_folder) are replaced, but never an input
    check_outputs([folder / f"{sub}{label}.ply" for label in labels], inputs=inputs or (), overwrite=True)
    with tempfile.TemporaryDirectory(prefix=".mlp-") as tmp, _keep_cwd():
        if sub:
            os.makedirs(os.path.join(tmp, sub))
        for i, label in zip(ids, labels, strict=True):
            ms.set_current_mesh(i)
            ms.save_current_mesh(
                os.path.join(tmp, f"{sub}{label}.ply"),
                binary=binary,
                save_vertex_quality=True,
                save_vertex_color=True,
            )
        ms.save_project(os.path.join(tmp, path.name))
        ms.set_current_mesh(current)
        with AtomicFiles(folder) as files:
            for label in labels:
                files.write(f"{sub}{label}.ply", Path(tmp, f"{sub}{label}.ply").read_bytes())
            files.write(path.name, Path(tmp, path.name).read_bytes())
    return files.written


def hausdorff_per_frame(anim: Animation, positions: np.ndarray) -> list[dict]:
    """Per frame, MeshLab's Hausdorff distance (``get_hausdorff_distance``) from the vertices of
    ``positions (F, N, 3)`` (``anim``'s cleaned vertices, e.g. a reconstruction) to ``anim``'s surface:
    ``[{"max", "mean", "rms"}, ...]``. Vertex to surface, so it never exceeds the largest vertex
    distance."""
    out = []
    for k in range(anim.n_frames):
        ms = meshset_from_animation(anim, polygons=False, layers=[k])
        rec = meshset_from_animation(anim, positions, polygons=False, layers=[k])
        ms.add_mesh(rec.current_mesh(), "reconstruction")
        d = ms.get_hausdorff_distance(
            sampledmesh=1,
            targetmesh=0,
            samplevert=True,
            sampleface=False,
            samplenum=rec.current_mesh().vertex_number(),
        )
        out.append({"max": float(d["max"]), "mean": float(d["mean"]), "rms": float(d["RMS"])})
    return out
