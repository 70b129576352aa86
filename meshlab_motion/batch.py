"""Compressing a library of sequences: one ``.mmc`` per sequence and a summary table.

``find_sequences(inputs)`` turns the command line's INPUTs into named sequences: a folder holding frame
files is one sequence; a one-file animation (``.usdc``, ``.pc2``, ...) is one; a folder without frame
files is a library whose sub-folders and animation files are sequences. ``batch(...)`` compresses each
with ``pipeline.compress`` as an independent job (``parallel.run_jobs``: local processes or Dask) and
never stops at a bad sequence: its one-line error goes into the summary and the others go on.
"""

from __future__ import annotations

import time
from dataclasses import asdict
from pathlib import Path

from . import exchange, parallel
from .errors import MeshlabMotionError, ParameterError
from .validation import check_workers

__all__ = ["batch", "compress_job", "find_sequences", "format_table"]


def _is_sequence_folder(p: Path) -> bool:
    return any(
        c.is_file() and not c.name.startswith(".") and c.suffix.lower() in exchange.FRAME_SUFFIXES
        for c in p.iterdir()
    )


def _is_animation_file(p: Path) -> bool:
    return p.is_file() and exchange.load.sequence_format(p) is not None


def _read_by(source) -> list:
    """What compressing ``source`` reads (``exchange.input_files``); a sequence that cannot be listed
    (a folder of no frames) is protected whole -- its own job reports it as a failed row."""
    try:
        return exchange.input_files(source)
    except MeshlabMotionError:
        return [Path(source)]


def find_sequences(inputs) -> list[tuple[str, str]]:
    """``[(name, source), ...]`` for the INPUTs (sequence folders, animation files, libraries).

    Names are the folder name or file stem; when two sequences share one, the parent folder's name is
    put in front (``walk__run``). A missing INPUT raises ``ParameterError`` (a bad call); a library
    folder with nothing in it too.
    """
    found: list[tuple[Path, Path]] = []  # (source, library root it was found in)
    for item in inputs:
        p = Path(item)
        if _is_animation_file(p):
            found.append((p, p.parent))
        elif p.is_dir():
            if _is_sequence_folder(p):
                found.append((p, p.parent))
                continue
            kids = exchange.natural_sorted(
                c for c in p.iterdir() if not c.name.startswith(".") and (c.is_dir() or _is_animation_file(c))
            )
            if not kids:
                raise ParameterError(f"{item}: holds no frame files, sequence folders or animation files")
            found.extend((c, p) for c in kids)
        elif p.exists():
            raise ParameterError(f"{item}: not a sequence (a folder of frames or an animation file)")
        else:
            raise ParameterError(f"{item}: no such folder or file")
    names = [s.stem if s.is_file() else s.name for s, _ in found]
    out = []
    for (src, _root), name in zip(found, names, strict=True):
        if names.count(name) > 1:
            name = f"{src.parent.name}__{name}"
        out.append((name, str(src)))
    seen: set[str] = set()
    for name, _ in out:
        if name in seen:
            raise ParameterError(f"two sequences would both be written as {name}.mmc; rename one")
        seen.add(name)
    return out


def compress_job(job: dict) -> dict:
    """Compress one sequence (a picklable job) and return its summary row; errors become the row's error."""
    from . import method, pipeline

    t = time.perf_counter()
    row = {"name": job["name"], "source": job["source"], "output": job["output"]}
    try:
        res = pipeline.compress(
            job["source"],
            job["output"],
            params=method.Params(**job["params"]),
            options=job["options"],
            overwrite=job["overwrite"],
            load_options=job.get("load_options"),
        )
    except (MeshlabMotionError, OSError) as exc:
        return {**row, "status": "failed", "error": str(exc), "seconds": round(time.perf_counter() - t, 3)}
    rep = res.report
    return {
        **row,
        "status": "ok",
        "frames": rep["frames"],
        "vertices": res.anim.cleaning.n_original,
        "faces": res.anim.polygons.n_polygons,
        "bytes": rep["file"]["bytes"],
        "bpvf": rep["file"]["bpvf"],
        "kg_error": rep["kg_error"],
        "seconds": round(time.perf_counter() - t, 3),
    }


def batch(
    inputs,
    outdir,
    *,
    params=None,
    options=None,
    workers: int = 1,
    scheduler=None,
    overwrite: bool = False,
    on_done=None,
    progress=None,
) -> dict:
    """Compress every sequence of ``inputs`` into ``outdir/<name>.mmc``; write ``outdir/summary.json``.

    Parameters
    ----------
    inputs : list of paths
        Sequence folders, animation files, or library folders (see :func:`find_sequences`).
    outdir : path
        Created if missing; may not be an input folder; existing ``.mmc`` files are only replaced with
        ``overwrite``.
    params : method.Params, optional
        Default ``codec.RECOMMENDED_PARAMS``.
    options : codec.EncodeOptions, optional
        How every file is coded (checked when built: a bad value fails before any sequence is read);
        default ``codec.EncodeOptions()``.
    workers, scheduler
        See ``parallel.run_jobs``; the files do not depend on them.
    on_done : callable, optional
        ``on_done(index, row)`` as each sequence finishes.
    progress : callable, optional
        ``progress(done, total)`` as each sequence finishes (``done`` of ``total`` sequences).

    Returns
    -------
    dict
        ``{"sequences": [row, ...], "ok": n, "failed": n, "seconds": s, "summary": path}``; a row has
        ``name, source, output, status`` and either ``frames, vertices, faces, bytes, bpvf, kg_error`` or
        ``error``.
    """
    from . import codec, method

    t0 = time.perf_counter()
    check_workers(workers, scheduler)
    if params is None:
        params = method.Params(**codec.RECOMMENDED_PARAMS)
    options = codec.EncodeOptions() if options is None else options
    if not isinstance(options, codec.EncodeOptions):
        raise ParameterError(f"options must be a codec.EncodeOptions, got {type(options).__name__}")
    seqs = find_sequences(inputs)
    out = Path(outdir).expanduser().resolve()
    targets = [out / f"{name}.mmc" for name, _ in seqs]
    # every file written (the .mmc files, the summary) against every file read, before any work
    read = [p for _, src in seqs for p in _read_by(src)]
    exchange.check_outputs(folders=[outdir], inputs=read, overwrite=True)  # may hold earlier results
    exchange.check_outputs([*targets, out / "summary.json"], inputs=read, overwrite=overwrite)
    out.mkdir(parents=True, exist_ok=True)
    jobs = [
        {
            "name": name,
            "source": src,
            "output": str(target),
            "params": asdict(params),
            "options": options,
            "overwrite": overwrite,
        }
        for (name, src), target in zip(seqs, targets, strict=True)
    ]
    n_done = [0]

    def finished(i, row):
        n_done[0] += 1
        if progress is not None:
            progress(n_done[0], len(jobs))
        if on_done is not None:
            on_done(i, row)

    rows = parallel.run_jobs(compress_job, jobs, workers=workers, scheduler=scheduler, on_done=finished)
    summary = {
        "sequences": rows,
        "ok": sum(r["status"] == "ok" for r in rows),
        "failed": sum(r["status"] != "ok" for r in rows),
        "params": asdict(params),
        "options": options.as_dict(),
        "seconds": round(time.perf_counter() - t0, 3),
    }
    summary["summary"] = str(exchange.write_json(out / "summary.json", summary))
    return summary


def format_table(summary: dict) -> str:
    """The printed form of a batch summary: one row per sequence, then the totals."""
    head = (
        f"{'sequence':<24} {'frames':>6} {'vertices':>8} {'bytes':>10} {'bpvf':>7} {'KG %':>7} "
        f"{'s':>7}  status"
    )
    lines = [head, "-" * len(head)]
    for r in summary["sequences"]:
        if r["status"] == "ok":
            lines.append(
                f"{r['name'][:24]:<24} {r['frames']:>6} {r['vertices']:>8} {r['bytes']:>10} "
                f"{r['bpvf']:>7.3f} {r['kg_error']:>7.3f} {r['seconds']:>7.2f}  ok"
            )
        else:
            lines.append(
                f"{r['name'][:24]:<24} {'':>6} {'':>8} {'':>10} {'':>7} {'':>7} {r['seconds']:>7.2f}  "
                f"FAILED: {r['error']}"
            )
    lines.append(
        f"{summary['ok']} of {summary['ok'] + summary['failed']} sequences compressed"
        + (f", {summary['failed']} failed" if summary["failed"] else "")
        + f" in {summary['seconds']:.1f} s; summary {summary['summary']}"
    )
    return "\n".join(lines)
