"""Exception hierarchy: bad files are told apart from bad calls.

``SequenceError``   a frame set on disk (or in memory) that cannot be used: missing, garbled,
                    connectivity not shared, NaN coordinates, ...
``BitstreamError``  a compressed file that is truncated, corrupt or forged.
``UnsupportedVersionError`` a compressed file of a format version this build does not read.
``ParameterError``  a call with parameters out of range (S > frames, alpha outside [0, 1], ...).

All derive from ``MeshlabMotionError`` and from ``ValueError``, so library users can catch
either; the CLI turns any of them into one line on stderr and exit status 2.
"""

from __future__ import annotations


class MeshlabMotionError(ValueError):
    """Base class of every error this package raises on purpose."""


class SequenceError(MeshlabMotionError):
    """A frame set that cannot be used (bad file, bad frame, connectivity not shared)."""


class BitstreamError(MeshlabMotionError):
    """A compressed file that is truncated, corrupt or inconsistent."""


class UnsupportedVersionError(BitstreamError):
    """A compressed file written in a format version this build cannot read."""


class ParameterError(MeshlabMotionError):
    """Parameters out of their valid range for the data they are applied to."""
