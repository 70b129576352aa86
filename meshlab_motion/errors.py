"""Exception hierarchy: bad files are told apart from bad calls.

``SequenceError``   a frame set on disk (or in memory) that cannot be used: missing, garbled,
                    connectivity not shared, NaN coordinates, ...
``BitstreamError``  a compressed file that is truncated, corrupt or forged.
``UnsupportedVersionError`` a compressed file of a format version this build does not read.
``ParameterError``  a call with parameters out of range (S > frames, alpha outside [0, 1], ...).
``RenderError``     headless rendering failed (no X server, the worker crashed or stalled twice).
``WorkerError``     a job's local worker process died (killed, out of memory) twice: once, and on its
                    retry in a new process (``parallel.Runner``); the message names the fragment.
``NoDisplayError``  no display to open a window on (``view``, ``gui`` without ``--do``).
``GuiError``        the interactive window could not be opened (no OpenGL context, polyscope failed).
``MissingDependencyError`` an optional package a job needs is not installed: one line naming the
                    package and the extra that installs it (``pip install 'meshlab-motion[usd]'``).

Warnings (not errors):

``DamagedFileWarning`` a compressed file that is cut short, has bytes after its end or a damaged
                    fragment table, decoded from what its complete, CRC-checked bytes allow: one line
                    naming the file, the bytes present and what was decoded.
``DroppedDataWarning`` something the input carries that a reader or writer
                    cannot keep (an attribute a format cannot hold, an OBJ statement that is not a polygon):
                    one line naming what is dropped, never a silent loss.
``LoadNotice``      a remark of the loader about something it accepted and repaired.
``RateWarning``     a rate target that cannot be met as asked (a KG target above what the coarsest step
                    gives): one line saying what was reached.
``CacheWarning``    the on-disk basis cache cannot be used; the process goes on without it.

The errors derive from ``MeshlabMotionError`` and from ``ValueError``, so library users can catch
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


class WorkerError(MeshlabMotionError):
    """A job whose local worker process died (killed, out of memory) on its first run and on its retry
    in a new process; the message names the job (the fragment and its frames)."""


class ParameterError(MeshlabMotionError):
    """Parameters out of their valid range for the data they are applied to.

    ``option``: the name of the one value at fault when there is one (the message then starts with
    it, e.g. ``"target_kg must be a positive number, got -1"``); :meth:`renamed` gives the same error
    under the name the user typed (``"--target-kg must be ..."`` on the command line).
    """

    def __init__(self, message: str = "", *, option: str | None = None):
        super().__init__(message)
        self.option = option

    def renamed(self, name: str) -> ParameterError:
        """This error with its option called ``name`` (itself when it names no option)."""
        text = str(self)
        if not self.option or not text.startswith(self.option):
            return self
        return ParameterError(name + text[len(self.option) :], option=name)


class DamagedFileWarning(UserWarning):
    """A compressed file cut short, with bytes after its end or a damaged fragment table: decoded from
    its complete, CRC-checked bytes; the message (one line) starts with the file's name and says the bytes
    present and what was decoded."""


class DroppedDataWarning(UserWarning):
    """Something the input carries cannot be kept (read or written); the message names it in one line."""


class LoadNotice(UserWarning):
    """A one-line remark of the loader about something it accepted and repaired (flipped quad diagonals
    made consistent, renumbered frames, missing material libraries); also kept in ``Animation.notices``.
    Front ends print it as a note, not as a problem."""


class RenderError(MeshlabMotionError):
    """Headless rendering failed (no X server, worker crashed or stalled twice)."""


class NoDisplayError(MeshlabMotionError):
    """No display to open a window on."""


class GuiError(MeshlabMotionError):
    """The window could not be opened (no display, no OpenGL)."""


class MissingDependencyError(MeshlabMotionError, ImportError):
    """An optional package is not installed: ``"reading .usdc needs the optional package usd-core: pip
    install 'meshlab-motion[usd]'"``. Raised by ``extras.require`` only, before the job's work.

    Also an ``ImportError``, so ``except ImportError`` around an optional feature still catches it.
    ``package`` (the distribution to install), ``extra`` (the extra that installs it) and ``what``
    (the job that needs it) are kept as attributes.
    """

    def __init__(self, what: str, package: str, extra: str, hint: str | None = None):
        super().__init__(
            f"{what} needs the optional package {package}: pip install 'meshlab-motion[{extra}]'"
            + (f", {hint}" if hint else "")
        )
        self.what, self.package, self.extra = what, package, extra


class RateWarning(UserWarning):
    """A rate target out of reach: the file is written at the nearest setting, the line says what it
    reached (``--target-kg 1000``: the coarsest step, KG 11.4 %)."""


class WriteNotice(UserWarning):
    """A one-line remark of a writer about a conversion the output format asks for (a Z-up stage turned
    to Y up for OBJ or glTF). Front ends print it as a note, not as a problem."""


class CacheWarning(UserWarning):
    """The on-disk basis cache cannot be used (a folder that cannot be written, a bad setting); the
    process goes on without it. One line naming the folder and the reason."""
