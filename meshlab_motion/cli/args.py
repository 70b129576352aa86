"""Arguments and checks shared by every front end (the ``meshlab-motion`` commands and ``filters/``), so
they cannot drift apart.

Inputs
    :func:`add_format_arguments` adds ``--prim PATH`` and ``--topology MESH`` (options of one-file
    formats); :func:`load_options` turns them into ``load_sequence`` options; :func:`input_paths` lists
    the files an input names (frame files, or the one animation file and its rest mesh), which an output
    must never overwrite.
Outputs
    :func:`check_sequence_output` refuses, before any long computation, a sequence output that is an
    input (file or folder), an input's folder, or exists (unless ``--overwrite``): a folder for OBJ
    frames, a file for one-file formats (``.usdc``, ``.pc2``, ``.glb``, ...). :func:`check_file_output`
    does the same for a single file (``.mmc``, reports).

(The lead moves ``add_input_arguments``, ``add_method_arguments``, ``params_from_args`` and
``add_rate_arguments`` here from ``cli/compress.py``.)
"""

from __future__ import annotations

from pathlib import Path

from ..errors import ParameterError


def add_format_arguments(p) -> None:
    """``--prim PATH`` (USD prim / glTF mesh / Alembic object) and ``--topology MESH`` (point caches)."""
    p.add_argument(
        "--prim",
        default=None,
        metavar="PATH",
        help="one-file inputs with several meshes: the USD Mesh prim, Alembic object or glTF mesh to read",
    )
    p.add_argument(
        "--topology",
        default=None,
        metavar="MESH",
        help="point caches (.pc2/.mdd): the rest mesh (OBJ/PLY/USD) whose polygons the positions move",
    )


def load_options(args) -> dict:
    """``{"prim": ..., "topology": ...}`` of the arguments given (none when not given)."""
    return {k: getattr(args, k) for k in ("prim", "topology") if getattr(args, k, None) is not None}


def input_paths(source, options: dict | None = None) -> list[Path]:
    """The files named by an input (resolved): frame files, or the animation file (+ its topology)."""
    from ..exchange.load import sequence_format
    from ..exchange.paths import resolve_frame_paths

    if sequence_format(source) is not None:
        from ..errors import SequenceError

        p = Path(source).expanduser()
        if not p.is_file():
            raise SequenceError(f"{source}: no such file")
        out = [p.resolve()]
    else:
        out = resolve_frame_paths(source)
    topo = (options or {}).get("topology")
    if topo is not None:
        out.append(Path(topo).expanduser().resolve())
    return out


def check_sequence_output(output, *, inputs=(), overwrite: bool = False) -> Path:
    """Refuse a bad sequence output early (see the module docstring); returns the absolute path."""
    from ..exchange.onefile import check_output_file
    from ..exchange.paths import check_output_dir
    from ..exchange.write import output_format

    if output_format(output) == "obj":
        return check_output_dir(output, inputs=inputs, overwrite=overwrite)
    return check_output_file(output, inputs=inputs, overwrite=overwrite)


def check_file_output(output, *, inputs=(), overwrite: bool = False, what: str = "file") -> Path:
    """Refuse a single output file that is a folder, an input, or exists (unless ``overwrite``)."""
    out = Path(output).expanduser().resolve()
    if out.is_dir():
        raise ParameterError(f"{output}: is a folder, expected a {what} name")
    for item in inputs or ():
        if Path(item).resolve() == out:
            raise ParameterError(f"{output}: is one of the inputs; choose another file name")
    if out.exists() and not overwrite:
        raise ParameterError(f"{output}: file exists; pass --overwrite to replace it")
    return out


def run_script(prog: str, parser, run, argv=None) -> int:
    """Parse ``argv`` with ``parser``, call ``run(args)``; what the package raises on purpose and file
    errors become one line ``"<prog>: error: ..."`` (exit status 2), each warning one line
    ``"<prog>: warning: ..."`` — the command line's behaviour, for ``filters/`` scripts."""
    import sys
    import warnings

    from ..errors import MeshlabMotionError

    args = parser.parse_args(argv)

    def show(message, category, filename, lineno, file=None, line=None):
        print(f"{prog}: warning: {message}", file=sys.stderr)

    with warnings.catch_warnings():
        warnings.showwarning = show
        try:
            return int(run(args) or 0)
        except (MeshlabMotionError, OSError) as exc:
            name = getattr(exc, "filename", None)
            text = f"{name}: {exc.strerror or exc}" if isinstance(exc, OSError) and name else str(exc)
            print(f"{prog}: error: {text}", file=sys.stderr)
            return 2
