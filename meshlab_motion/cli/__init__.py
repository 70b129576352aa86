"""The ``meshlab-motion`` command.

Each sub-command lives in its own module of this package, which defines ``register(subparsers)``
(adding its parser, with ``func`` set to the function that runs it). Errors the package raises on
purpose (``MeshlabMotionError``) and file-system errors become one line on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from .. import __version__
from ..errors import MeshlabMotionError

# Sub-command modules, in the order ``--help`` lists them.
COMMAND_MODULES = ["validate", "compress", "codec", "view", "gui"]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="meshlab-motion",
        description="Motion-aware compression of mesh animation sequences (folders of OBJ frames).",
    )
    parser.add_argument("--version", action="version", version=f"meshlab-motion {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMAND_MODULES:
        importlib.import_module(f"{__name__}.{name}").register(sub)
    return parser


def fail(message: str) -> int:
    """Print one error line and return exit status 2."""
    print(f"meshlab-motion: error: {message}", file=sys.stderr)
    return 2


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except MeshlabMotionError as exc:
        return fail(str(exc))
    except (FileNotFoundError, IsADirectoryError, NotADirectoryError, PermissionError) as exc:
        name = exc.filename if exc.filename else ""
        return fail(f"{name}: {exc.strerror or exc}" if name else str(exc))
    except KeyboardInterrupt:
        print("meshlab-motion: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
