"""Writing a sequence: the output path chooses the format (a folder means OBJ frames).

``write_sequence(output, anim, positions)`` is what every command that writes a sequence calls
(``clean``, ``compress --reconstruct``, ``decompress``, the ``gui``'s save, ``filters/``): it puts the
positions back in the input's vertex order and hands them, with the input's polygons and attributes
(``anim.surface``), to the format's writer.
"""

from __future__ import annotations

import dataclasses
import warnings
from pathlib import Path

import numpy as np

from ..clean import cleaned_surface
from ..errors import DroppedDataWarning, ParameterError, WriteNotice
from ..sequence import Animation, Surface, restore_input_order
from . import formats
from .materials import parse_mtl

__all__ = ["STREAMED_FORMATS", "SequenceStream", "output_format", "sequence_outputs", "write_sequence"]

#: formats whose coordinates are Y up by convention (glTF by its specification; OBJ, Alembic and point
#: caches as Blender, Maya and Houdini read them), unlike a Z-up USD stage
Y_UP_FORMATS = ("obj", "gltf", "alembic", "pointcache")
#: Z up -> Y up: (x, y, z) -> (x, z, -y), the turn Blender's exporters apply
Z_TO_Y_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
#: formats written block by block as the frames come (:class:`SequenceStream`): OBJ frames and point
#: caches; USD, Alembic and glTF are written from all the frames at once (``write_sequence``)
STREAMED_FORMATS = tuple(f.name for f in formats.FORMATS if f.stream is not None)


def output_format(output) -> str:
    """``"obj"`` for a folder (existing, or a path without a known animation suffix), else the name of
    the one-file format its suffix names (``"usd"``, ``"pointcache"``, ``"gltf"``, ...;
    ``formats.one_file_format``)."""
    p = Path(output)
    suffix = p.suffix.lower()
    fmt = formats.one_file_format(suffix)
    if fmt is not None:
        if p.is_dir():
            raise ParameterError(f"{output}: is a folder; a {suffix} output is one file")
        if fmt.write is None:  # pragma: no cover - every one-file format is written today
            raise ParameterError(f"{output}: {fmt.title} is read, not written")
        return fmt.name
    if suffix in (*formats.FRAME_SUFFIXES, ".mmc") and not p.is_dir():
        raise ParameterError(
            f"{output}: a sequence is written to a folder (OBJ frames) or to one of "
            f"{', '.join(sorted(formats.ONE_FILE_SUFFIXES))}, not to a single {suffix} file"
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
        surface = cleaned_surface(anim)
    fmt = output_format(output)
    if fmt in Y_UP_FORMATS and (surface.extras.get("usd") or {}).get("upAxis") == "Z":
        frames, surface = y_up(frames, surface)
        warnings.warn(f"{Path(output).name}: the Z-up USD coordinates are turned to Y up for {fmt} "
                      "((x, y, z) -> (x, z, -y), as Blender's exporters do)", WriteNotice, stacklevel=2)
    written = formats.by_name(fmt).write(
        output,
        frames,
        surface,
        anim.names,
        moved=moved,
        overwrite=overwrite,
        inputs=inputs,
        precision=precision,
    )
    _warn_missing_textures(surface, Path(output) if fmt == "obj" else Path(output).parent, Path(output).name)
    return written


def _warn_missing_textures(surface: Surface, folder: Path, what: str) -> None:
    """One warning naming the texture files the written materials reference (relative to ``folder``,
    where the output's readers look) that are not there: images are referenced, never copied."""
    if not surface.materials:
        return
    refs = [m["base_color_texture"] for m in parse_mtl(surface.materials.values()).values()
            if m.get("base_color_texture")]
    missing = [r for r in dict.fromkeys(refs)
               if "://" not in r and not (Path(r) if Path(r).is_absolute() else folder / r).exists()]
    if missing:
        warnings.warn(f"{what}: texture files referenced but not beside the output (images are not "
                      f"copied): {', '.join(missing)}", DroppedDataWarning, stacklevel=3)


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


class SequenceStream:
    """:func:`write_sequence` (``layout="input"``, moved positions) for frames that come block by block,
    as a decoder's fragments do: memory holds one block, and the output stays all-or-nothing.

    >>> with SequenceStream(output, inputs=[mmc]) as out:           # doctest: +SKIP
    ...     codec.decode_file(mmc, sink=out.write)

    ``write(block, total)`` takes an ``Animation`` of the next frames (their names, cleaning record with
    their removed positions, surface with their ``mtllib``) out of ``total`` frames in all: the first
    block opens the format's ``FrameStream`` (outputs checked, header written), every block is put back
    in the input's vertex order (``sequence.restore_input_order``), turned Y up like ``write_sequence``
    does for a Z-up USD source, and handed on (normals recomputed per frame). The files appear when the
    ``with`` block ends without an error; on an error no output file and no temporary is left, and an
    existing output is untouched. Only :data:`STREAMED_FORMATS`; ``written`` as ``write_sequence``.
    """

    def __init__(self, output, *, overwrite: bool = False, inputs=None, precision: int | None = None):
        self.output, self.overwrite, self.inputs, self.precision = output, overwrite, inputs, precision
        self.fmt = output_format(output)
        if self.fmt not in STREAMED_FORMATS:
            raise ParameterError(f"{output}: a {self.fmt} file is written from all its frames at once, "
                                 "not as they come (see write_sequence)")
        self.written: list[Path] = []
        self._writer = None
        self._surface = None
        self._turn = False

    def __enter__(self) -> SequenceStream:
        return self

    def write(self, block: Animation, total: int) -> None:
        """Write the frames of ``block`` (see the class docstring)."""
        frames = restore_input_order(block.frames, block.cleaning)
        surface = block.polygons
        if self._writer is None:
            self._turn = self.fmt in Y_UP_FORMATS and (surface.extras.get("usd") or {}).get("upAxis") == "Z"
            if self._turn:
                warnings.warn(f"{Path(self.output).name}: the Z-up USD coordinates are turned to Y up for "
                              f"{self.fmt} ((x, y, z) -> (x, z, -y), as Blender's exporters do)", WriteNotice,
                              stacklevel=2)
        if self._turn:
            frames, surface = y_up(frames, surface)
        if self._writer is None:
            fmt = formats.by_name(self.fmt)
            args = (surface, frames.shape[1]) if fmt.frames else (surface, frames.shape[1], int(total))
            writer = fmt.stream(self.output, *args, overwrite=self.overwrite, inputs=self.inputs,
                                precision=self.precision)
            self._writer = writer.__enter__()
        self._writer.write(frames, block.names, surface.mtllib)
        self._surface = surface

    def __exit__(self, exc_type, exc, tb) -> bool:
        if self._writer is None:
            return False
        self._writer.__exit__(exc_type, exc, tb)
        self.written = list(self._writer.written)
        if exc_type is None and self.written:  # as write_sequence does
            out = Path(self.output)
            _warn_missing_textures(self._surface, out if self.fmt == "obj" else out.parent, out.name)
        return False
