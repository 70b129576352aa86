"""MPEG-4 AFX FAMC (the openFAMC reference software) on our sequences: its rate–KG curve beside ours.

Usage (from the project root, after ``benchmarks/famc/build.sh``)::

    MESHLAB_MOTION_FAMC=/path/to/build .venv/bin/python benchmarks/famc.py \
        [--sequences sample horse cow] [--quick] [--out benchmarks/results] [--keep DIR]

For each sequence it sweeps FAMC's settings (``FULL``: ``qCoord`` residual bits, ``qAT``
affine-transform bits, skinning weights or none, lifting or DCT residuals, the first frame's SC3DMC
bits), runs our codec as
``compress -o`` does at ``--target-kg 0.5/0.2/0.1``, and writes ``rd_famc.md`` / ``rd_famc.json``:
every FAMC point, both Pareto fronts, and ours/FAMC bpvf at KG 0.5, 0.2 and 0.1 % (issue 17's goal:
at most 2/3 at 0.5 and 0.2 %). ``benchmarks/rd.py`` imports :func:`run_famc` for its FAMC column.

How FAMC is run, and what is counted (everything the decoder needs besides the face list it shares
with the first frame's stream):

* **Input.** The encoder reads a VRML 2.0 file: an ``IndexedFaceSet`` (the static mesh, here frame 0
  as decoded by the first-frame coder, so encoder and decoder predict from the same mesh) and a
  ``CoordinateInterpolator`` with frames 1 … F−1. The whole sequence is one animation segment
  (``sizeAnimSeg -1``; the README of openFAMC says multi-segment encoding does not work).
* **Motion partition.** This build of the software has no automatic partitioner (``globalRMSE -1``
  reads ``<name>_partition.txt``; anything else is one cluster), so :func:`motion_partition` makes a
  40-cluster partition the way FAMC's motion model is fitted: k-means on the vertex trajectories, then
  Lloyd iterations that give each vertex the cluster whose per-frame affine motion (fitted by least
  squares from frame 0) predicts its trajectory best. The labels are coded in FAMC's stream.
* **First frame.** Coded with the static-mesh coder of the same sources (o3dgc's SC3DMC/TFAN,
  ``test_o3dgc -c -qc B``); its ``.s3d`` bytes are added to the stream's. SC3DMC reorders vertices; the
  decoded positions are matched back to the input's vertex order (checked: a bijection whose every
  vertex lies within half a quantization step of its original).
* **Output.** The decoder writes the frames as a VRML interpolator (``%f``: 6 decimals); KG is
  measured on frame 0 as SC3DMC decoded it plus FAMC's F−1 frames, in the input's vertex order, with
  ``baselines.kg_independent``.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))

import baselines as bl  # noqa: E402

ENV = "MESHLAB_MOTION_FAMC"
#: clusters of the motion partition given to the encoder (issue 17 measured FAMC with 40)
N_CLUSTERS = 40
#: FAMC's transformType as its encoder's code reads it (its usage text has 0 and 1 swapped)
TRANSFORMS = {0: "lifting", 1: "DCT"}
#: the settings swept: ``(transform, qCoord, qAT, ratioWeights, first-frame bits)``. Chosen on the
#: sample (tuning data; see benchmarks/README.md, "FAMC"): DCT beats lifting (5.4 vs 3.0 bpvf at KG
#: 0.06 %), qAT 12 beats 10, 11 and 14, and ratioWeights 1 (no skinning weights: at 40 clusters they
#: cost 10–17 KB of the sample's 30) beats 0.3 and 0.05 from KG 0.1 % up; the first frame at 10 bits
#: adds 0.008–0.027 % KG (frame 0 only: encoder and decoder predict from the decoded mesh), 12 bits at
#: the finest settings. The others stay in the sweep as witnesses.
FULL = ([(1, q, 12, 1.0, 10) for q in (1, 2, 3, 4, 5)] + [(1, 6, 12, 1.0, 12)]
        + [(1, 1, 10, 1.0, 9), (1, 1, 8, 1.0, 9)])  # coarser motion and first frame: towards KG 0.5 %
#: the settings that lost on the sample, run there with ``--witnesses``
WITNESSES = [(1, 4, 12, 0.3, 10), (1, 3, 12, 0.05, 12), (0, 3, 12, 1.0, 10), (1, 3, 11, 1.0, 10),
             (1, 3, 14, 1.0, 10)]
QUICK = [(1, q, 12, 1.0, 10) for q in (2, 4)]
RATIO_GOAL = 2 / 3
KG_LEVELS = (0.5, 0.2, 0.1)
GOAL_KG = (0.5, 0.2)


class FamcUnavailable(RuntimeError):
    """The FAMC binaries are not built or not found (the benchmark skips FAMC and says why)."""


@dataclass(frozen=True)
class FamcBinaries:
    encoder: Path
    decoder: Path
    static_coder: Path

    @property
    def where(self) -> Path:
        return self.encoder.parent


def famc_binaries(where: str | os.PathLike | None = None) -> FamcBinaries:
    """The built FAMCEncoder, FAMCDecoder and test_o3dgc in ``where`` (default: ``$MESHLAB_MOTION_FAMC``).

    Raises
    ------
    FamcUnavailable
        With the reason (variable unset, folder or a binary missing), for a one-line skip message.
    """
    where = where or os.environ.get(ENV)
    if not where:
        raise FamcUnavailable(f"{ENV} is not set (build with benchmarks/famc/build.sh, then "
                              f"{ENV}=<build dir>)")
    d = Path(where).expanduser()
    missing = [n for n in ("FAMCEncoder", "FAMCDecoder", "test_o3dgc")
               if not (d / n).is_file() or not os.access(d / n, os.X_OK)]
    if missing:
        raise FamcUnavailable(f"{d}: no executable {', '.join(missing)} "
                              "(benchmarks/famc/build.sh builds them)")
    return FamcBinaries(d / "FAMCEncoder", d / "FAMCDecoder", d / "test_o3dgc")


# ----------------------------------------------------------------------------------- partition


def motion_partition(frames: np.ndarray, k: int = N_CLUSTERS, *, iterations: int = 10,
                     seed: int = 0) -> np.ndarray:
    """Vertex clusters that move by one affine map per frame, for FAMC's motion model.

    Parameters
    ----------
    frames : (F, N, 3) float array
    k : number of clusters (fewer if N < k)
    iterations : Lloyd iterations of the affine reassignment after the k-means start
    seed : seed of the k-means++ start

    Returns
    -------
    (N,) int64 array
        Labels 0 … k−1, every one used. Starts from k-means on the trajectories (the (F·3)-vectors of
        each vertex relative to the frame's centroid); each iteration fits, per cluster and frame, the
        affine map from frame 0 by least squares and gives each vertex the cluster whose maps predict
        its whole trajectory with the smallest squared error. An emptied cluster is restarted at the
        worst-predicted vertex.
    """
    from scipy.cluster.vq import kmeans2

    x = np.asarray(frames, dtype=np.float64)
    n_frames, n, _ = x.shape
    k = int(min(k, n))
    rng = np.random.default_rng(seed)
    feats = (x - x.mean(axis=1, keepdims=True)).transpose(1, 0, 2).reshape(n, -1)
    _, labels = kmeans2(feats, k, minit="++", seed=rng)
    labels = _compact_labels(labels, k, np.zeros(n))
    h = np.c_[x[0], np.ones(n)]  # (N, 4) homogeneous rest positions
    for _ in range(iterations):
        err = np.empty((k, n))
        for c in range(k):
            idx = np.flatnonzero(labels == c)
            maps = np.einsum("kn,fnd->fkd", np.linalg.pinv(h[idx]), x[:, idx])  # (F, 4, 3)
            err[c] = ((np.einsum("nk,fkd->fnd", h, maps) - x) ** 2).sum(axis=(0, 2))
        new = np.argmin(err, axis=0)
        new = _compact_labels(new, k, err[new, np.arange(n)])
        if np.array_equal(new, labels):
            break
        labels = new
    return labels.astype(np.int64)


def _compact_labels(labels: np.ndarray, k: int, cost: np.ndarray) -> np.ndarray:
    """``labels`` with every one of 0 … k−1 used: an empty label takes the costliest vertex of a
    cluster that keeps at least one other."""
    labels = np.asarray(labels, dtype=np.int64).copy()
    for c in range(k):
        if np.any(labels == c):
            continue
        counts = np.bincount(labels, minlength=k)
        movable = counts[labels] > 1
        v = int(np.argmax(np.where(movable, cost, -np.inf)))
        labels[v] = c
    return labels


# ------------------------------------------------------------------------------------- formats


def write_vrml(path: Path, first: np.ndarray, faces: np.ndarray, rest: np.ndarray) -> None:
    """The VRML 2.0 file FAMCEncoder reads: an IndexedFaceSet holding ``first`` (N, 3) and ``faces``
    (M, 3), and a CoordinateInterpolator with the frames ``rest`` (F', N, 3) (none for a static file)."""
    with open(path, "w") as fh:
        fh.write("#VRML V2.0 utf8\n\nGroup {\n children [\n  Shape {\n   geometry IndexedFaceSet {\n"
                 "    coord DEF co Coordinate {\n     point [\n")
        np.savetxt(fh, first, fmt="%.9g", newline=",\n")
        fh.write("     ]\n    }\n    coordIndex [\n")
        np.savetxt(fh, np.c_[faces, np.full(len(faces), -1)], fmt="%d", delimiter=", ", newline=",\n")
        fh.write("    ]\n   }\n  }\n")
        if len(rest):
            seconds = max(len(rest) / 25, 1)
            fh.write(f"  DEF ts TimeSensor {{\n   cycleInterval {seconds:g}\n   loop TRUE\n  }}\n")
            fh.write("  DEF ci CoordinateInterpolator {\n   key [\n")
            np.savetxt(fh, np.linspace(0.0, 1.0, len(rest)), fmt="%.9g")
            fh.write("   ]\n   keyValue [\n")
            np.savetxt(fh, rest.reshape(-1, 3), fmt="%.9g", newline=",\n")
            fh.write("   ]\n  }\n")
        fh.write(" ]\n}\n")
        if len(rest):
            fh.write("ROUTE ts.fraction_changed TO ci.set_fraction\nROUTE ci.value_changed TO co.point\n")


def read_vrml_interpolator(path: Path, n_vertices: int) -> np.ndarray:
    """Frames (F', N, 3) of the CoordinateInterpolator in FAMCDecoder's ``<name>_dec.wrl``."""
    text = Path(path).read_text()
    at = text.find("CoordinateInterpolator")
    at = text.find("keyValue", at) if at >= 0 else -1
    if at < 0:
        raise RuntimeError(f"{path}: no CoordinateInterpolator keyValue (decoder output unreadable)")
    start = text.index("[", at) + 1
    values = np.array(text[start:text.index("]", start)].replace(",", " ").split(), dtype=np.float64)
    if values.size % (3 * n_vertices):
        raise RuntimeError(f"{path}: {values.size} values are not whole frames of {n_vertices} vertices")
    return values.reshape(-1, n_vertices, 3)


def write_obj(path: Path, vertices: np.ndarray, faces: np.ndarray) -> None:
    with open(path, "w") as fh:
        np.savetxt(fh, vertices, fmt="v %.9g %.9g %.9g")
        np.savetxt(fh, faces + 1, fmt="f %d %d %d")


def read_obj(path: Path) -> tuple[np.ndarray, np.ndarray]:
    v, f = [], []
    for line in Path(path).read_text().splitlines():
        if line.startswith("v "):
            v.append(line.split()[1:4])
        elif line.startswith("f "):
            f.append([w.split("/")[0] for w in line.split()[1:4]])
    return np.array(v, dtype=np.float64), np.array(f, dtype=np.int64) - 1


# ------------------------------------------------------------------------------------------ runs


def _run(cmd: list, cwd: Path, what: str) -> float:
    t0 = time.perf_counter()
    r = subprocess.run([str(c) for c in cmd], cwd=cwd, capture_output=True, text=True, errors="replace")
    dt = time.perf_counter() - t0
    if r.returncode != 0:
        tail = (r.stdout + r.stderr).strip().splitlines()[-3:]
        raise RuntimeError(f"{what} failed (exit {r.returncode}) in {cwd}: {' | '.join(tail)}")
    return dt


def code_first_frame(bins: FamcBinaries, first: np.ndarray, faces: np.ndarray, bits: int,
                     work: Path) -> tuple[np.ndarray, int, float, float]:
    """Frame 0 through SC3DMC (o3dgc) at ``bits``.

    Returns
    -------
    decoded : (N, 3) float array, in the input's vertex order
    n_bytes : int, the ``.s3d`` stream
    encode_s, decode_s : float, wall-clock seconds
    """
    from scipy.spatial import cKDTree

    write_obj(work / "ff.obj", first, faces)
    enc_s = _run([bins.static_coder, "-c", "-i", "ff.obj", "-qc", bits], work, "test_o3dgc -c")
    dec_s = _run([bins.static_coder, "-d", "-i", "ff.s3d"], work, "test_o3dgc -d")
    v, f = read_obj(work / "ff_dec.obj")
    if len(v) != len(first) or len(f) != len(faces):
        raise RuntimeError(f"SC3DMC decoded {len(v)} vertices / {len(f)} faces, expected "
                           f"{len(first)} / {len(faces)}")
    _, nearest = cKDTree(v).query(first)
    decoded = v[nearest]
    step = (first.max(axis=0) - first.min(axis=0)).max() / (2 ** bits - 1)
    dist = np.abs(decoded - first).max()
    if dist > step:  # half a step on every axis is the most quantization can move a vertex
        raise RuntimeError(f"SC3DMC first frame: a vertex is {dist:.3g} from its input, more than a "
                           f"quantization step {step:.3g} (the vertex matching failed)")
    if len(np.unique(nearest)) != len(first):
        # coincident vertices may share a decoded point; their positions are then identical anyway
        same = len(np.unique(np.round(decoded / step).astype(np.int64), axis=0))
        if same != len(np.unique(nearest)):
            raise RuntimeError("SC3DMC first frame: decoded vertices could not be matched to the input")
    return decoded, (work / "ff.s3d").stat().st_size, enc_s, dec_s


_SECTION = re.compile(r"^(Head\.|G\.M\.|Keys|Part\.|A\.T\.|Weights|Coord\.|Normal|Color|Total)\s+([\d.]+)",
                      re.M)
SECTION_NAMES = {"Head.": "header", "G.M.": "global_motion", "Keys": "keys", "Part.": "partition",
                 "A.T.": "affine_transforms", "Weights": "weights", "Coord.": "residuals"}


@dataclass
class FamcRun:
    decoded: np.ndarray  # (F, N, 3), input vertex order
    stream_bytes: int
    first_frame_bytes: int
    encode_s: float
    decode_s: float
    sections: dict = field(default_factory=dict)  # bytes by the encoder's log (KB rounded to 10 bytes)

    @property
    def n_bytes(self) -> int:
        return self.stream_bytes + self.first_frame_bytes


def famc_run(bins: FamcBinaries, original: np.ndarray, faces: np.ndarray, partition: np.ndarray, *,
             transform: int, q_coord: int, q_at: int, first_bits: int, ratio_weights: float,
             work: Path, first=None) -> FamcRun:
    """Encode ``original`` (F, N, 3) with FAMC and decode it (one segment, ``partition`` as its clusters).

    ``first`` is frame 0 as the static coder decoded it with its byte count and times (computed here
    when None).
    """
    work.mkdir(parents=True, exist_ok=True)
    if first is None:
        first = code_first_frame(bins, original[0], faces, first_bits, work)
    ff, ff_bytes, ff_enc, ff_dec = first
    name = "seq"
    for stale in work.glob(f"{name}*"):
        stale.unlink()
    write_vrml(work / f"{name}.wrl", ff, faces, original[1:])
    np.savetxt(work / f"{name}_partition.txt", partition, fmt="%d")  # ends with a newline, as it must
    args = [bins.encoder, name, -1, transform, -1, ratio_weights, q_at, q_coord, 8, 8, 8,
            0, 1, 1, -1, 3, 1, 1, 1, 1, "stat.txt"]
    enc_s = _run(args, work, "FAMCEncoder")
    log = (work / f"{name}_Encoding_log.txt").read_text(errors="replace")
    sections = {SECTION_NAMES[m.group(1)]: round(float(m.group(2)) * 1024)
                for m in _SECTION.finditer(log) if m.group(1) in SECTION_NAMES}
    # the decoder predicts from <name>FF.wrl, which the encoder wrote with 6 decimals: write it again
    # with the exact values the encoder read
    write_vrml(work / f"{name}FF.wrl", ff, faces, np.empty((0,) + ff.shape))
    dec_s = _run([bins.decoder, name, 1], work, "FAMCDecoder")
    rest = read_vrml_interpolator(work / f"{name}_dec.wrl", original.shape[1])
    if rest.shape[0] != original.shape[0] - 1:
        raise RuntimeError(f"FAMCDecoder returned {rest.shape[0]} frames, expected {original.shape[0] - 1}")
    decoded = np.concatenate([ff[None], rest])
    return FamcRun(decoded, (work / f"{name}.mp4").stat().st_size, ff_bytes, enc_s + ff_enc,
                   dec_s + ff_dec, sections)


def run_famc(original: np.ndarray, faces: np.ndarray, grid: list, log, *, bins: FamcBinaries,
             keep: Path | None = None, partition: np.ndarray | None = None,
             partition_s: float = 0.0) -> list[dict]:
    """FAMC's rate–KG points in ``rd.py``'s format (codec ``"famc"``), one per setting of ``grid``
    (``(transform, qCoord, qAT, ratioWeights, first-frame bits)`` tuples, as ``FULL``).

    Every point's encode time includes the partition's (``partition_s`` when it is passed in)."""
    from rd import _point

    t0 = time.perf_counter()
    if partition is None:
        partition = motion_partition(original)
    part_s = time.perf_counter() - t0 + partition_s
    clusters = int(len(np.unique(partition)))
    log(f"  famc: {clusters}-cluster motion partition in {part_s:.1f} s")
    root = Path(keep) if keep else Path(tempfile.mkdtemp(prefix="famc-"))
    firsts = {}
    points = []
    try:
        for transform, q, q_at, rw, bits in grid:
            if bits not in firsts:
                d = root / f"ff{bits}"
                d.mkdir(parents=True, exist_ok=True)
                firsts[bits] = code_first_frame(bins, original[0], faces, bits, d)
            work = root / f"t{transform}_q{q}_at{q_at}_rw{rw:g}_ff{bits}"
            r = famc_run(bins, original, faces, partition, transform=transform, q_coord=q, q_at=q_at,
                         first_bits=bits, ratio_weights=rw, work=work, first=firsts[bits])
            kg = bl.kg_independent(original, r.decoded)
            setting = f"{TRANSFORMS[transform]} qCoord={q} qAT={q_at} ratioWeights={rw:g} first={bits}b"
            points.append(_point(
                "famc", setting, r.n_bytes, original.shape, kg, kg, r.encode_s + part_s, r.decode_s,
                transform=TRANSFORMS[transform], q_coord=q, q_at=q_at, ratio_weights=rw,
                first_frame_bits=bits, stream_bytes=r.stream_bytes, first_frame_bytes=r.first_frame_bytes,
                sections=r.sections, clusters=clusters))
            log(f"  famc {setting}: {points[-1]['bpvf']:7.3f} bpvf  KG {kg:.4f} %  "
                f"(first frame {r.first_frame_bytes} B, enc {r.encode_s:.1f} s)")
            if not keep:
                shutil.rmtree(work, ignore_errors=True)
    finally:
        if not keep:
            shutil.rmtree(root, ignore_errors=True)
    return points


# ------------------------------------------------------------------------------------------ main


def ratio_rows(points: list[dict], levels=KG_LEVELS) -> list[dict]:
    """bpvf of ours (default) and FAMC at each KG level (log-log on each Pareto front) and the ratio."""
    from rd import bpvf_at_kg, pareto_front

    fronts = {c: pareto_front([p for p in points if p["codec"] == c]) for c in ("ours", "famc")}
    rows = []
    for kg in levels:
        ours, fam = bpvf_at_kg(fronts["ours"], kg), bpvf_at_kg(fronts["famc"], kg)
        ratio = ours / fam if ours is not None and fam is not None else None
        judged = ratio is not None and kg in GOAL_KG  # the goal is at KG 0.5 and 0.2 % only
        rows.append({"kg": kg, "ours": ours, "famc": fam, "ours/famc": ratio,
                     "pass": bool(ratio <= RATIO_GOAL) if judged else None})
    return rows


def markdown(results: dict) -> str:
    from rd import _fmt, pareto_front

    lines = ["# FAMC (MPEG-4 AFX reference software) against our default", "",
             "FAMC: openFAMC e5fac9d built with `benchmarks/famc/build.sh`, run by `benchmarks/famc.py`. "
             "FAMC's bytes are its `.mp4` stream plus the first frame's SC3DMC `.s3d` stream (same "
             "sources); ours are the whole `.mmc` file as `compress -o` writes it (the defaults: "
             "`--choose auto`, fragments, the face order kept). bpvf = 8·bytes / (frames × vertices); KG "
             "in percent by `baselines.kg_independent` in the input's vertex order; bpvf at a KG level "
             "interpolated in log-log on each codec's Pareto front (— where its sweep does not reach it). "
             f"Goal (issue 17): ours/FAMC ≤ {RATIO_GOAL:.3g} at KG 0.5 and 0.2 %.", ""]
    for name, res in results.items():
        info = res["info"]
        lines += [f"## {name}", "", f"Command: `{res['command']}`; our package: {res['package']}; "
                  f"1-min load average at the end {res['load_average_1min']:.1f} on 2 cores.", "",
                  f"`{info['path']}`: {info['frames']} frames × {info['vertices']} "
                  f"vertices × {info['faces']} triangles; FAMC motion partition: {res['clusters']} "
                  "clusters.", "",
                  "| KG % | ours bpvf | FAMC bpvf | ours/FAMC (≤ 0.667) |", "|---:|---:|---:|---:|"]
        for r in ratio_rows(res["points"]):  # from the points: merged runs are judged together
            verdict = "" if r["pass"] is None else (" pass" if r["pass"] else " FAIL")
            lines.append(f"| {r['kg']:g} | {_fmt(r['ours'])} | {_fmt(r['famc'])} | "
                         f"{_fmt(r['ours/famc'])}{verdict} |")
        lines += ["", "| codec | setting | bytes | of which first frame | bpvf | KG % | encode s | "
                  "decode s | on front |", "|---|---|---:|---:|---:|---:|---:|---:|:---:|"]
        for codec in ("famc", "ours"):
            mine = [p for p in res["points"] if p["codec"] == codec]
            front = {id(p) for p in pareto_front(mine)}
            for p in sorted(mine, key=lambda p: p["bpvf"]):
                lines.append(f"| {codec} | {p['setting']} | {p['bytes']} | "
                             f"{p.get('first_frame_bytes', '—')} | {p['bpvf']:.3f} | {p['kg']:.4f} | "
                             f"{p['encode_s']:.1f} | {p['decode_s']:.1f} | "
                             f"{'✓' if id(p) in front else ''} |")
        best = [p for p in pareto_front([p for p in res["points"] if p["codec"] == "famc"])
                if "sections" in p]
        if best:
            lines += ["", "Where FAMC's bytes go on its front (bytes by its encoder's log, KB to 10 bytes):",
                      "",
                      "| setting | first frame | " + " | ".join(SECTION_NAMES.values()) + " |",
                      "|---|---:|" + "---:|" * len(SECTION_NAMES)]
            for p in best:
                cells = " | ".join(str(p["sections"].get(s, "—")) for s in SECTION_NAMES.values())
                lines.append(f"| {p['setting']} | {p['first_frame_bytes']} | {cells} |")
        lines.append("")
    return "\n".join(lines)


def main(argv=None) -> int:
    import rd

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sequences", nargs="+", default=["sample", "horse", "cow"], choices=list(rd.SEQUENCES))
    ap.add_argument("--famc", help=f"folder of the built binaries (default ${ENV})")
    ap.add_argument("--quick", action="store_true", help="two FAMC settings, ours at the KG targets only")
    ap.add_argument("--witnesses", action="store_true", help="also the settings that lost on the sample")
    ap.add_argument("--skip-ours", action="store_true", help="FAMC only")
    ap.add_argument("--settings", nargs="+", metavar="T,Q,AT,RW,FF",
                    help="run these FAMC settings (transform,qCoord,qAT,ratioWeights,first-frame bits) "
                         "instead of the sweep")
    ap.add_argument("--append", action="store_true",
                    help="add the points to the sequence's existing rd_famc_<seq>.json (with --skip-ours "
                         "its earlier points of ours are kept)")
    ap.add_argument("--report", action="store_true", help="only rebuild rd_famc.md from rd_famc_<seq>.json")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    ap.add_argument("--keep", type=Path, help="keep FAMC's files (VRML in and out, streams, logs) here")
    args = ap.parse_args(argv)
    cmd = "benchmarks/famc.py " + " ".join(sys.argv[1:] if argv is None else argv)
    if args.report:
        return write_report(args.out, cmd)
    try:
        bins = famc_binaries(args.famc)
    except FamcUnavailable as exc:
        print(f"famc: skipped: {exc}")
        return 1
    revision = f"working tree; `meshlab_motion/codec` last committed at {rd.codec_revision()}"
    grid = QUICK if args.quick else FULL + (WITNESSES if args.witnesses else [])
    if args.settings:
        grid = [(int(t), int(q), int(at), float(rw), int(ff))
                for t, q, at, rw, ff in (x.split(",") for x in args.settings)]
    t_start = time.perf_counter()
    ran = 0
    for name in args.sequences:
        path = rd.sequence_path(name)
        if path is None:
            print(f"{name}: skipped, not on this machine")
            continue
        anim, original, faces = rd.load_reference(path)
        print(f"{name}: {original.shape[0]} frames × {original.shape[1]} vertices", flush=True)
        t0 = time.perf_counter()
        partition = motion_partition(original)
        points = run_famc(original, faces, grid, lambda m: print(m, flush=True), bins=bins,
                          keep=args.keep / name if args.keep else None, partition=partition,
                          partition_s=time.perf_counter() - t0)
        if not args.skip_ours:
            params_kw, options_kw = rd.ours_variants()["ours"]
            settings = [options_kw | {"target_kg": kg} for kg in KG_LEVELS]
            settings += [options_kw | {"quality": q} for q in ((7.0,) if args.quick else (7.0, 12.0))]
            points += rd.run_ours(anim, original, settings, lambda m: print(m, flush=True), codec="ours",
                                  params_kw=params_kw)
        earlier = args.out / f"rd_famc_{name}.json"
        if args.append and earlier.is_file():
            old = json.loads(earlier.read_text())
            points = old["points"] + points
            cmd = f"{old['command']}; {cmd}"
        info = {"path": os.path.relpath(path, ROOT), "frames": int(original.shape[0]),
                "vertices": int(original.shape[1]), "faces": int(faces.shape[0])}
        res = {"info": info, "points": points, "rows": ratio_rows(points),
               "clusters": int(len(np.unique(partition))), "package": revision, "command": cmd,
               "famc_build": str(bins.where), "load_average_1min": os.getloadavg()[0],
               "seconds": time.perf_counter() - t_start}
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / f"rd_famc_{name}.json").write_text(json.dumps(res, indent=1, default=float) + "\n")
        write_report(args.out, cmd)
        ran += 1
    if not ran:
        print("no sequence found: nothing written")
        return 1
    print(f"wrote {args.out / 'rd_famc.md'} in {time.perf_counter() - t_start:.0f} s")
    return 0


def write_report(out: Path, cmd: str) -> int:
    """``rd_famc.md`` from every ``rd_famc_<seq>.json`` in ``out`` (runs of one sequence each may be
    made separately, in parallel)."""
    results = {}
    for name in ("sample", "horse", "cow"):
        f = out / f"rd_famc_{name}.json"
        if f.is_file():
            results[name] = json.loads(f.read_text())
    if not results:
        print(f"no rd_famc_<seq>.json in {out}")
        return 1
    (out / "rd_famc.md").write_text(markdown(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
