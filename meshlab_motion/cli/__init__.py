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

# Sub-command modules, in the order ``--help`` lists them.
COMMAND_MODULES = ["validate", "compress", "codec", "view", "gui", "batch", "formats"]


def build_parser() -> argparse.ArgumentParser:
    from .args import OneLineParser

    parser = OneLineParser(
        prog="meshlab-motion",
        description="Motion-aware compression of mesh animation sequences: folders of OBJ, OFF or PLY "
        "frames, USD, Alembic, glTF and PC2/MDD files (`meshlab-motion formats` lists them).",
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
    """Run a sub-command: errors the package raises on purpose and file errors are one line and exit 2,
    warnings one line each (``cli.args.run_script``, which ``filters/`` scripts use too)."""
    from .args import run_script

    try:
        return run_script("meshlab-motion", build_parser(), lambda args: args.func(args), argv)
    except KeyboardInterrupt:
        print("meshlab-motion: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
