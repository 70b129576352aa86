"""Real compressed files (``.mmc``): fragments, quantization, embedded bit-plane coding, container, decoder.

``encode_animation(anim, params, options) -> bytes`` writes a self-contained file (format version 2:
temporal fragments, each decodable on its own); ``encode_stream(source, params, output)`` does the same
reading frames fragment by fragment and writing the file as it goes; ``options`` is one
:class:`EncodeOptions` (rate target, fragments, shapes, ``workers`` local processes or a Dask
``scheduler``, ...), checked when built. ``decode_bytes(data)`` / ``decode_file(path, frames=...)``
rebuild the animation (only the fragments holding the frames asked for), ``iter_decode(path)``
fragment by fragment; ``file_info(data)`` lists the header, sections and fragments. Version-1 files are still
read. The format is specified field by field in ``docs/bitstream.md``.
"""

from __future__ import annotations

from pathlib import Path

from .bitstream import FORMAT_VERSION, MAGIC, READ_VERSIONS
from .decode import Decoded, decode_bytes, decode_file, file_info, iter_decode
from .encode import bpvf, choose_params, encode_animation, encode_stream
from .fragments import FrameSource
from .options import (
    DEFAULT_BOUNDARIES,
    DEFAULT_FRAGMENT_FRAMES,
    DEFAULT_QUALITY,
    DEFAULT_SHAPES,
    RECOMMENDED_PARAMS,
    EncodeOptions,
    RateTarget,
)
from .shared import CodecCache


def read_file(path) -> bytes:
    """The bytes of an ``.mmc`` file."""
    return Path(path).read_bytes()


def info(path) -> dict:
    """:func:`file_info` of a file on disk (reads only the header, sections and fragment heads)."""
    return file_info(Path(path))


__all__ = [
    "DEFAULT_BOUNDARIES",
    "DEFAULT_FRAGMENT_FRAMES",
    "DEFAULT_QUALITY",
    "DEFAULT_SHAPES",
    "RECOMMENDED_PARAMS",
    "choose_params",
    "FORMAT_VERSION",
    "MAGIC",
    "READ_VERSIONS",
    "CodecCache",
    "Decoded",
    "EncodeOptions",
    "FrameSource",
    "RateTarget",
    "bpvf",
    "decode_bytes",
    "decode_file",
    "encode_animation",
    "encode_stream",
    "file_info",
    "info",
    "iter_decode",
    "read_file",
]
