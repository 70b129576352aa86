"""Quality-annotated exports for MeshLab: PLY per frame and field, MeshLab projects and filter scripts.

MeshLab reads one per-vertex scalar from a PLY, its ``quality``; pymeshlab neither writes custom
attributes to PLY nor reads extra PLY properties back. So for every field :func:`annotate_sequence`
writes, in the input's vertex order and connectivity::

    OUTDIR/<field>/<frame stem>.ply     quality = field, colours baked with the field's fixed scale
    OUTDIR/<field>.mlp                  MeshLab project opening the whole sequence as layers
    OUTDIR/recolor_<field>.mlx          "Colorize by vertex Quality" with that field's fixed scale
    OUTDIR/recolor_by_quality.mlx       the same filter with MeshLab's automatic (per-mesh) range
    OUTDIR/all_fields/<frame stem>.ply  every field as an extra float vertex property (quality = error)

File formats: the ``.mlp`` is the XML MeshLab and pymeshlab write (``MeshLabProject`` / ``MeshGroup`` /
``MLMesh filename label visible`` / ``MLMatrix44``); the ``.mlx`` is a ``FilterScript`` with the filter
``Colorize by vertex Quality`` (pymeshlab: ``compute_color_from_scalar_per_vertex``; parameters
``minVal``, ``maxVal``, ``perc``, ``zeroSym``, ``colorMap`` with ``Turbo`` = 4 in MeshLab 2023.12+).
"""

from __future__ import annotations

import dataclasses
import sys
import warnings
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np
from tqdm import tqdm

from .errors import DroppedDataWarning, ParameterError
from .exchange import AtomicFiles, atomic_write_text, check_outputs, write_ply
from .exchange.ply import ply_uvs
from .fields import FIELD_NAMES, FieldScale, field_scales
from .sequence import restore_input_field, restore_input_order
from .vis import colormap

# MeshLab's "Colorize by vertex Quality" colour-map enum (MeshLab 2023.12 .. 2025.07).
MESHLAB_COLORMAPS = ("RGB", "Viridis", "Plasma", "Cividis", "Turbo", "RdPu")


def mlp_text(mesh_files, labels) -> str:
    """The XML of a MeshLab project that opens ``mesh_files`` (paths relative to the project) as layers."""
    mesh_files, labels = list(mesh_files), list(labels)
    if len(mesh_files) != len(labels):
        raise ParameterError(f"{len(mesh_files)} mesh files for {len(labels)} labels")
    identity = "1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1 "
    lines = ["<!DOCTYPE MeshLabDocument>", "<MeshLabProject>", " <MeshGroup>"]
    for i, (path, label) in enumerate(zip(mesh_files, labels, strict=True)):
        lines += [
            f"  <MLMesh idInFile=\"-1\" filename={quoteattr(Path(path).as_posix())}"
            f" label={quoteattr(str(label))} visible=\"{1 if i == 0 else 0}\">",
            "   <MLMatrix44>",
            identity,
            "</MLMatrix44>",
            "  </MLMesh>",
        ]
    lines += [" </MeshGroup>", " <RasterGroup/>", "</MeshLabProject>", ""]
    return "\n".join(lines)


def mlx_text(*, lo: float = 0.0, hi: float = 0.0, percentile: float = 0.0, zero_symmetric: bool = False,
             colormap_name: str = "Turbo") -> str:
    """The XML of a MeshLab filter script that colours a mesh from its vertex quality.

    Parameters
    ----------
    lo, hi : float
        Quality values at the two ends of the colour map; ``lo == hi == 0`` lets MeshLab use each
        mesh's own range.
    percentile : float
        MeshLab's percentile crop (0 = none).
    zero_symmetric : bool
        Widen the range to be symmetric around zero (signed fields).
    colormap_name : str
        One of :data:`MESHLAB_COLORMAPS`.
    """
    if colormap_name not in MESHLAB_COLORMAPS:
        raise ParameterError(f"MeshLab colour map must be one of {MESHLAB_COLORMAPS}, got {colormap_name!r}")
    if not 0.0 <= percentile <= 100.0:
        raise ParameterError(f"percentile must be in [0, 100], got {percentile}")
    enum = " ".join(f'enum_val{i}="{name}"' for i, name in enumerate(MESHLAB_COLORMAPS))
    return "\n".join([
        "<!DOCTYPE FilterScript>",
        "<FilterScript>",
        ' <filter name="Colorize by vertex Quality">',
        f'  <Param type="RichFloat" value="{float(lo)!r}" name="minVal" description="Min"/>',
        f'  <Param type="RichFloat" value="{float(hi)!r}" name="maxVal" description="Max"/>',
        f'  <Param type="RichDynamicFloat" value="{float(percentile)!r}" min="0" max="100" name="perc"'
        ' description="Percentile Crop [0..100]"/>',
        f'  <Param type="RichBool" value="{"true" if zero_symmetric else "false"}" name="zeroSym"'
        ' description="Zero Symmetric"/>',
        f'  <Param type="RichEnum" value="{MESHLAB_COLORMAPS.index(colormap_name)}" name="colorMap"'
        f' description="Color Map" enum_cardinality="{len(MESHLAB_COLORMAPS)}" {enum}/>',
        " </filter>",
        "</FilterScript>",
        "",
    ])


def annotate_sequence(
    anim, fields: dict[str, np.ndarray], outdir, *, scales: dict[str, FieldScale] | None = None,
    geometry: np.ndarray | None = None, overwrite: bool = False, inputs=None, progress: bool = False,
) -> dict:
    """Write the quality-annotated PLY files, MeshLab projects and filter scripts of a sequence.

    Parameters
    ----------
    anim : Animation
        Gives the frame names, the cleaning record (to write in the input's vertex order), the input's
        polygons (``anim.polygons``: written with their own sizes, and their texture coordinates as
        MeshLab's per-corner ``texcoord``) and, by default, the vertex positions. What a PLY cannot hold
        here (normals, groups, materials; vertex colours, replaced by the field's) is named in one
        ``DroppedDataWarning``.
    fields : dict[str, (F, N) float array]
        Fields on the cleaned vertices, e.g. from :func:`meshlab_motion.fields.vertex_fields`.
    outdir : path
        Output folder (created; must be empty unless ``overwrite``; never an input folder).
    scales : dict[str, FieldScale], optional
        Colour scales; by default :func:`meshlab_motion.fields.field_scales` of ``fields``.
    geometry : (F, N, 3) float array, optional
        Positions to write (e.g. the reconstruction); default ``anim.frames``.
    overwrite : bool
    inputs : list of paths, optional
        Input files or folders, which ``outdir`` must not be nor hold (``exchange.check_outputs``).
    progress : bool
        A tqdm bar on stderr.

    Returns
    -------
    dict
        ``{"fields": {name: {"folder", "project", "script", "lo", "hi"}}, "all_fields": folder,
        "recolor": script, "frames": F}`` with paths relative to ``outdir``.
    """
    if not fields:
        raise ParameterError("no fields to annotate")
    F, N = anim.n_frames, anim.n_vertices
    for name, values in fields.items():
        if np.shape(values) != (F, N):
            raise ParameterError(f"field {name!r} has shape {np.shape(values)}, expected {(F, N)}")
    scales = field_scales(fields) if scales is None else scales
    (out,) = check_outputs(folders=[outdir], inputs=inputs or (), overwrite=overwrite)
    cleaning = anim.cleaning
    positions = restore_input_order(anim.frames if geometry is None else geometry, cleaning)
    faces = anim.polygons
    has_statement = {k for _, k, _ in faces.statements}
    uv_ok = faces.uv is None or any(x is not None for x in ply_uvs(faces, cleaning.n_original))
    if not uv_ok:
        faces = dataclasses.replace(faces, uv=None, uv_index=None)
    left = [
        what
        for what, has in (
            ("texture coordinates (seams on polygons)", not uv_ok),
            ("normals", faces.normals is not None),
            ("groups", bool(has_statement & {"o", "g", "s"})),
            ("materials", bool(faces.mtllib) or "usemtl" in has_statement),
            ("vertex colours", faces.colors is not None),
        )
        if has
    ]
    if left:
        warnings.warn(
            "annotate's PLY files keep the input's polygons"
            + ("" if not uv_ok or faces.uv is None else " and texture coordinates")
            + ", not its " + ", ".join(left),
            DroppedDataWarning,
            stacklevel=2,
        )
    stems = [Path(n).stem for n in anim.names]
    if len(set(stems)) != len(stems):
        raise ParameterError("frame names are not unique once their extension is removed")
    restored = {name: restore_input_field(np.asarray(v, dtype=np.float64), cleaning)
                for name, v in fields.items()}
    colors = {name: colormap.to_uint8(scales[name].colors(v)) for name, v in restored.items()}

    names = list(fields)
    bar = None
    if progress:
        bar = tqdm(total=F * (len(names) + 1), desc="annotate", unit="file", file=sys.stderr,
                   leave=False, disable=not sys.stderr.isatty())  # quiet when piped
    summary: dict = {"fields": {}, "frames": F}
    for name in names:
        (out / name).mkdir(parents=True, exist_ok=True)
        for i, stem in enumerate(stems):
            write_ply(out / name / f"{stem}.ply", positions[i], faces, quality=restored[name][i],
                      colors=colors[name][i])
            if bar is not None:
                bar.update(1)
        files = [f"{name}/{stem}.ply" for stem in stems]
        atomic_write_text(out / f"{name}.mlp", mlp_text(files, stems))
        sc = scales[name]
        summary["fields"][name] = {"folder": name, "project": f"{name}.mlp", "script": f"recolor_{name}.mlx",
                                   "lo": sc.lo, "hi": sc.hi}
    write_recolor_scripts(out, {name: scales[name] for name in names})
    write_all_fields(out / "all_fields", anim, faces, restored, scales, positions,
                     progress=None if bar is None else lambda: bar.update(1))
    if bar is not None:
        bar.close()
    summary["all_fields"] = "all_fields"
    summary["recolor"] = "recolor_by_quality.mlx"
    return summary


def write_recolor_scripts(outdir, scales: dict[str, FieldScale]) -> list[Path]:
    """``outdir/recolor_<field>.mlx`` ("Colorize by vertex Quality" on each field's fixed scale) and
    ``outdir/recolor_by_quality.mlx`` (MeshLab's own range), all-or-nothing."""
    with AtomicFiles(outdir) as files:
        for name, sc in scales.items():
            script = mlx_text(lo=sc.lo, hi=sc.hi, zero_symmetric=sc.kind == "diverging")
            files.write(f"recolor_{name}.mlx", script)
        files.write("recolor_by_quality.mlx", mlx_text())
    return files.written


def write_all_fields(folder, anim, faces, restored: dict[str, np.ndarray], scales: dict[str, FieldScale],
                     positions: np.ndarray, *, progress=None) -> Path:
    """``folder/<frame stem>.ply`` per frame: ``positions (F, N0, 3)`` (the input's vertices) on
    ``faces`` (a ``Surface`` or ``(M, 3)`` triangles), every field of ``restored`` (``(F, N0)`` each, on
    the input's vertices) as a float vertex property, quality and colours those of ``error`` (or of the
    first field). ``progress()`` after each file."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    main = "error" if "error" in restored else next(iter(restored))
    colors = colormap.to_uint8(scales[main].colors(restored[main]))
    for i, name in enumerate(anim.names):
        write_ply(folder / f"{Path(name).stem}.ply", positions[i], faces, quality=restored[main][i],
                  colors=colors[i], extra={n: v[i] for n, v in restored.items()})
        if progress is not None:
            progress()
    return folder


__all__ = [
    "FIELD_NAMES", "MESHLAB_COLORMAPS", "annotate_sequence", "mlp_text", "mlx_text", "write_all_fields",
    "write_recolor_scripts",
]
