"""``meshlab-motion batch INPUT... -o OUTDIR``: compress a library of sequences.

Each INPUT is a sequence (a folder of frames, or an animation file) or a folder of them. Every
sequence becomes OUTDIR/<name>.mmc; a bad sequence is reported and skipped, the others go on.
OUTDIR/summary.json and a printed table give frames, vertices, bytes, bpvf, KG error and seconds per
sequence. Exit status 0 when every sequence succeeded, 1 when some failed, 2 for a bad call.
``--workers N`` compresses N sequences at a time in local processes; ``--scheduler ADDRESS`` sends them
to a Dask distributed cluster. The files do not depend on either.
"""

from __future__ import annotations

import sys

from .args import (
    FILE_DEFAULTS,
    FrameProgress,
    add_method_arguments,
    add_parallel_arguments,
    add_rate_arguments,
    encode_options,
    params_from_args,
)


def run_batch(args) -> int:
    from .. import batch

    params = params_from_args(args, FILE_DEFAULTS)
    options = encode_options(args, parallel=False)  # --workers/--scheduler run sequences, not fragments
    bar = FrameProgress(enabled=False if args.quiet else None, desc="sequences", unit="sequence")

    def done(i, row):
        bar.note(f"{row['name']}: {'ok' if row['status'] == 'ok' else 'FAILED'}")

    try:
        summary = batch.batch(
            args.inputs,
            args.output,
            params=params,
            options=options,
            workers=1 if args.workers is None else args.workers,
            scheduler=args.scheduler,
            overwrite=args.overwrite,
            on_done=done,
            progress=bar,
        )
    finally:
        bar.close()
    if not args.quiet:
        print(batch.format_table(summary))
    else:
        for row in summary["sequences"]:
            if row["status"] != "ok":
                print(f"meshlab-motion: {row['name']}: {row['error']}", file=sys.stderr)
    return 0 if summary["failed"] == 0 else 1


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "batch",
        help="compress a library of sequences, one .mmc each, with a summary table",
        description=__doc__.split("\n\n")[1],
    )
    p.add_argument(
        "inputs", nargs="+", metavar="INPUT", help="sequence folders, animation files, or folders of them"
    )
    p.add_argument("-o", "--output", required=True, metavar="OUTDIR", help="folder for the .mmc files")
    add_method_arguments(p)
    add_rate_arguments(p)
    add_parallel_arguments(p, "sequences")
    p.add_argument("--overwrite", action="store_true", help="replace existing .mmc files and summary.json")
    p.add_argument("-q", "--quiet", action="store_true", help="print only failures")
    p.set_defaults(func=run_batch)
