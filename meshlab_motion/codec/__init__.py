"""Real compressed files (``.mmc``): quantization, embedded bit-plane coding, container, decoder.

``encode_animation(anim, params, ...) -> bytes`` writes a self-contained file; ``decode_bytes(data)``
rebuilds the animation from it alone; ``file_info(data)`` lists its header and sections. The format
is specified field by field in ``docs/bitstream.md``.
"""

from __future__ import annotations

from pathlib import Path

from .bitstream import FORMAT_VERSION, MAGIC
from .decode import CodedLabels, Decoded, decode_bytes, file_info
from .encode import DEFAULT_QUALITY, RECOMMENDED_PARAMS, bpvf, encode_animation


def read_file(path) -> bytes:
    """The bytes of an ``.mmc`` file."""
    return Path(path).read_bytes()


def info(path) -> dict:
    """:func:`file_info` of a file on disk."""
    return file_info(read_file(path))


__all__ = [
    "DEFAULT_QUALITY",
    "RECOMMENDED_PARAMS",
    "FORMAT_VERSION",
    "MAGIC",
    "CodedLabels",
    "Decoded",
    "bpvf",
    "decode_bytes",
    "encode_animation",
    "file_info",
    "info",
    "read_file",
]
