"""Writing a sequence: the output path chooses the format (a folder means OBJ frames).

``write_sequence(output, anim, positions)`` is what every command that writes a sequence calls
(``clean``, ``compress --reconstruct``, ``decompress``, the ``gui``'s save, ``filters/``): it puts the
positions back in the input's vertex order and hands them, with the input's polygons and attributes
(``anim.surface``), to the format's writer.
"""

from __future__ import annotations

import dataclasses
import importlib
import warnings
from pathlib import Path

import numpy as np

from ..errors import ParameterError, WriteNotice
from ..sequence import Animation, Surface, restore_input_order
from .load import SEQUENCE_FORMATS

__all__ = ["output_format", "sequence_outputs", "write_sequence"]

#: formats whose coordinates are Y up by convention (glTF by its specification; OBJ, Alembic and point
#: caches as Blender, Maya and Houdini read them), unlike a Z-up USD stage
Y_UP_FORMATS = ("obj", "gltf", "alembic", "pointcache")
#: Z up -> Y up: (x, y, z) -> (x, z, -y), the turn Blender's exporters apply
Z_TO_Y_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


def output_format(output) -> str:
    """``"obj"`` for a folder (existing, or a path without a known animation suffix), else the module
    name in ``load.SEQUENCE_FORMATS`` (``"usd"``, ``"pointcache"``, ``"gltf"``, ...)."""
    p = Path(output)
    suffix = p.suffix.lower()
    if suffix in SEQUENCE_FORMATS:
        if p.is_dir():
            raise ParameterError(f"{output}: is a folder; a {suffix} output is one file")
        return SEQUENCE_FORMATS[suffix]
    if suffix in (".obj", ".ply", ".off", ".mmc") and not p.is_dir():
        raise ParameterError(
            f"{output}: a sequence is written to a folder (OBJ frames) or to one of "
            f"{', '.join(sorted(SEQUENCE_FORMATS))}, not to a single {suffix} file"
        )
    return "obj"


def sequence_outputs(*outputs) -> tuple[list, list]:
    """``(files, folders)``: each sequence output as ``outputs.check_outputs`` takes it (a folder of OBJ
    frames, or one file of a one-file format, by :func:`output_format`); ``None`` entries left out."""
    files, folders = [], []
    for out in outputs:
        if out is not None:
            (folders if output_format(out) == "obj" else files).append(out)
    return files, folders


def write_sequence(
    output,
    anim: Animation,
    positions=None,
    *,
    layout: str = "input",
    overwrite: bool = False,
    inputs=None,
    precision: int | None = None,
) -> list[Path]:
    """Write an animation in the format its output path names.

    Parameters
    ----------
    output : str or PathLike
        A folder (OBJ frames named after ``anim.names``) or a one-file format (``.usdc``, ``.pc2``, ...).
    anim : Animation
        Names, cleaning record and surface (polygons, UVs, normals, materials) of the sequence.
    positions : (F, N, 3) float array, optional
        Positions of ``anim``'s cleaned vertices to write instead of ``anim.frames`` (a reconstruction
        or a decoded file). Normals are then recomputed from them (``sequence.recompute_normals``).
    layout : {"input", "cleaned"}
        ``"input"``: the input's vertex order, polygons and attributes (results of the method, decoded
        files). ``"cleaned"``: the cleaned vertices with the input's polygons mapped onto them
        (``clean``).
    overwrite, inputs
        Refuse an output that is an input, or that exists, unless ``overwrite`` (see
        ``outputs.check_outputs``).
    precision : int, optional
        Significant digits of coordinates in text formats (``None``: exact).

    Returns
    -------
    list of Path written (all-or-nothing: see ``atomic``).
    """
    if layout not in ("input", "cleaned"):
        raise ParameterError(f"layout must be 'input' or 'cleaned', got {layout!r}")
    moved = positions is not None
    frames = np.asarray(anim.frames if positions is None else positions, dtype=np.float64)
    if frames.shape[1:] != anim.frames.shape[1:] or frames.shape[0] != anim.n_frames:
        raise ParameterError(f"positions have shape {frames.shape}, the animation {anim.frames.shape}")
    if layout == "input":
        frames = restore_input_order(frames, anim.cleaning)
        surface = anim.polygons
    else:
        from ..clean import cleaned_surface

        surface = cleaned_surface(anim)
    fmt = output_format(output)
    if fmt in Y_UP_FORMATS and (surface.extras.get("usd") or {}).get("upAxis") == "Z":
        frames, surface = y_up(frames, surface)
        warnings.warn(f"{Path(output).name}: the Z-up USD coordinates are turned to Y up for {fmt} "
                      "((x, y, z) -> (x, z, -y), as Blender's exporters do)", WriteNotice, stacklevel=2)
    module = importlib.import_module(f"{__package__}.{fmt}")
    return module.write_sequence(
        output,
        frames,
        surface,
        anim.names,
        moved=moved,
        overwrite=overwrite,
        inputs=inputs,
        precision=precision,
    )


def y_up(frames: np.ndarray, surface: Surface) -> tuple[np.ndarray, Surface]:
    """``frames (F, N, 3)`` and ``surface`` of a Z-up USD stage turned to Y up (:data:`Z_TO_Y_UP`): the
    positions, the normals' values (custom normals in local frames turn with the mesh by themselves),
    and ``extras["usd"]["upAxis"]`` set to ``"Y"`` so that a USD written from the result says so."""
    rot = Z_TO_Y_UP.T
    extras = {**surface.extras, "usd": {**surface.extras["usd"], "upAxis": "Y"}}
    turned = dataclasses.replace(
        surface,
        normals=None if surface.normals is None else surface.normals @ rot,
        normal_frames=None if surface.normal_frames is None else surface.normal_frames @ rot,
        extras=extras,
    )
    return frames @ rot, turned
