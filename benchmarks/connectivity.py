"""Connectivity bytes per fixture: ours keeping the face order, ours with ``face_order="any"``, Draco.

For every fixture (the first frame's faces; the input's triangles, fan triangles of polygons):

* **ours, keep**: what a file's connectivity section holds with ``--face-order keep`` (the smallest
  mode, ``connectivity.encode_faces``; the faces come back in their order and corner order) and the
  mode chosen (0-2: the order-keeping coders of version 2, 3: the traversal);
* **ours, any**: the same with ``face_order="any"`` (the same oriented triangles in the decoder's
  traversal order), split into the *structure* (Edgebreaker symbols, handle pairs, boundary cones,
  non-manifold splits, degenerate faces) and the *vertex labels* (which input vertex every traversal
  vertex is: ours always keeps the vertex order; Draco does not);
* **labels (model)**: the vertex labels' bytes and their chain model (``permutation.CHAINS_*``: 0/1
  stride-1 chains over neighbours, 2 strides over earlier neighbours);
* **face order (key)**: the bytes of the face order block of the traversal keeping the order (the
  traversal mode forced, so that it is listed when another mode is smaller) and ``key`` when it is coded
  relative to the faces sorted by their vertex labels (``FLAG_FACE_KEY``);
* **version 2 coders**: the smallest of the modes 0-2 (what a version-2 file holds);
* **keep, shuffled**: ours keeping the order of the same faces shuffled (seed 0): the order then costs
  about ``log2(F!)``, which the table lists beside it;
* **Draco**: DracoPy (Google Draco's mesh encoder, Edgebreaker) of the same vertices and triangles. Its
  file always holds positions, so they are made as cheap as Draco allows: quantized to 1 bit per axis
  (its lowest setting), the smallest over compression levels 0..10. ``Draco q1`` is that size (an upper
  bound of its connectivity); ``Draco est.`` subtracts the position cost extrapolated to 0 bits,
  ``2 S(1) - S(2)`` with ``S(q)`` the size at ``q`` bits (same level): positions cost about the same
  per extra bit at these depths (measured: horse 275 bytes from 1 to 2 bits, 373 from 2 to 3). Draco
  does not keep the vertex order nor the face order; ``Draco, orders kept`` is its
  ``preserve_order=True`` output at 1 bit (its sequential coder: what keeping them costs in Draco).

Bits per triangle = 8 x bytes / triangles. Timings: one encode (ours, keep and any), wall clock on the
shared 2-core machine.

    .venv/bin/python benchmarks/connectivity.py            # -> results/connectivity.{json,md}
    .venv/bin/python benchmarks/connectivity.py --fixtures horse cow
    .venv/bin/python benchmarks/connectivity.py --corpus /work/lab/corpus   # + every sequence's first frame
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from meshlab_motion import exchange  # noqa: E402
from meshlab_motion.codec import connectivity as cn  # noqa: E402
from meshlab_motion.codec.entropy import read_blob, read_uvarints  # noqa: E402

DATA = ROOT / ".." / "shared" / "data"
RESULTS = ROOT / "benchmarks" / "results"
STRUCTURE = ("head", "symbols", "explicit", "apexes", "duplicates", "duplicate offsets", "degenerate")
LABELS = ("label set", "labels")


def _first_frame(path: Path):
    """Faces, vertex count and positions of the first frame as read (no cleaning: the input's)."""
    a = exchange.load_sequence(path, frames="0:1", clean=False)
    cl = a.cleaning
    return cl.original_faces, cl.n_original, a.frames[0]


def _golden():
    from golden.make_golden import wave_grid

    X, faces, _ = wave_grid()
    return faces, X.shape[1], X[0]


FIXTURES = {
    "horse-gallop": lambda: _first_frame(DATA / "horse-gallop"),
    "cow": lambda: _first_frame(DATA / "cow"),
    "camel-remeshed-01": lambda: _first_frame(DATA / "camel-remeshed" / "camel-gallop-01.off"),
    "sample creature": lambda: _first_frame(ROOT / "samples" / "creature"),
    "blender-tris": lambda: _first_frame(ROOT / "tests" / "data" / "blender-tris"),
    "blender-quads (fans)": lambda: _first_frame(ROOT / "tests" / "data" / "blender-quads"),
    "golden grid 9x9": _golden,
}


def log2_factorial(n: int) -> float:
    return math.lgamma(n + 1) / math.log(2)


def draco_sizes(faces: np.ndarray, vertices: np.ndarray) -> dict:
    """Draco's sizes at 1 and 2 position bits (best level at 1 bit), and with the orders kept."""
    import DracoPy

    V = np.asarray(vertices, dtype=np.float64)
    F = np.asarray(faces, dtype=np.uint32)
    best = None
    for level in range(11):
        s1 = len(DracoPy.encode(V, F, quantization_bits=1, compression_level=level))
        if best is None or s1 < best[0]:
            best = (s1, level)
    s1, level = best
    s2 = len(DracoPy.encode(V, F, quantization_bits=2, compression_level=level))
    kept = len(DracoPy.encode(V, F, quantization_bits=1, compression_level=10, preserve_order=True))
    est = 2 * s1 - s2  # None when the extrapolation fails (positions nearly free at 1 and 2 bits)
    return {"q1": s1, "q2": s2, "level": level, "estimate": est if est > 0 else None, "orders_kept": kept}


def _block(data: bytes, name: str) -> bytes:
    """One block of a traversal connectivity code (``cn.TRAVERSAL_BLOCKS``)."""
    pos = cn.connectivity_parts(data)["head"]
    for block in cn.TRAVERSAL_BLOCKS:
        b, pos = read_blob(data, pos, name)
        if block == name:
            return b
    raise KeyError(name)


def measure(name: str, faces: np.ndarray, n_vertices: int, vertices: np.ndarray) -> dict:
    M = int(faces.shape[0])
    t = time.perf_counter()
    keep = cn.encode_connectivity(faces, n_vertices, face_order="keep")
    t_keep = time.perf_counter() - t
    t = time.perf_counter()
    anyo = cn.encode_connectivity(faces, n_vertices, face_order="any")
    t_any = time.perf_counter() - t
    for code in (keep, anyo):  # the table's bytes decode to what they claim
        if not np.array_equal(cn.decode_faces(code.data, M, n_vertices), code.apply(faces)):
            raise RuntimeError(f"{name}: connectivity does not decode to its faces")
    parts = cn.connectivity_parts(anyo.data)
    traversal = parts["mode"] == cn.MODE_TRAVERSAL
    shuffled = faces[np.random.default_rng(0).permutation(M)]
    keep_shuffled = len(cn.encode_faces(shuffled, n_vertices))
    v2 = len(cn.encode_faces(faces, n_vertices, modes=cn.MODES_V2))
    tr = cn.encode_faces(faces, n_vertices, modes=[cn.MODE_TRAVERSAL])
    labels = _block(tr, "labels")
    _, lpos = read_uvarints(labels, 1, 0)
    order = _block(tr, "face order") if tr[1] & cn.FLAG_ORDER_KEPT else b""
    row = {
        "fixture": name,
        "triangles": M,
        "vertices": int(n_vertices),
        "keep": {"bytes": len(keep.data), "mode": int(keep.data[0]), "seconds": round(t_keep, 3)},
        "any": {
            "bytes": len(anyo.data),
            "mode": int(anyo.data[0]),
            "seconds": round(t_any, 3),
            "structure": sum(parts.get(k, 0) for k in STRUCTURE) if traversal else None,
            "labels": sum(parts.get(k, 0) for k in LABELS) if traversal else None,
        },
        "labels": {"bytes": len(labels), "model": int(labels[lpos])},
        "face_order": {"bytes": len(order), "keyed": bool(tr[1] & cn.FLAG_FACE_KEY)},
        "keep_shuffled": keep_shuffled,
        "version2_coders": v2,
        "log2_factorial_bytes": log2_factorial(M) / 8,
    }
    try:
        row["draco"] = draco_sizes(faces, vertices)
    except ImportError:
        row["draco"] = None
    return row


def bpt(n_bytes, M) -> str:
    return "–" if n_bytes is None else f"{8 * n_bytes / M:.2f}"


def table(rows: list[dict]) -> str:
    head = (
        "| fixture | triangles | version 2 coders | ours keep: bytes (mode) | bits/tri | ours any: bytes "
        "| bits/tri | structure | labels | labels (model) | face order (key) | keep, shuffled "
        "| log2(F!) bytes | Draco q1 | Draco est. | bits/tri (est.) | Draco, orders kept |\n|" + "---|" * 17
    )
    lines = [head]
    for r in rows:
        M, d = r["triangles"], r["draco"] or {}
        a, k = r["any"], r["keep"]
        st = "–" if a["structure"] is None else a["structure"]
        lab = "–" if a["labels"] is None else a["labels"]
        lines.append(
            f"| {r['fixture']} | {M} | {r['version2_coders']} | {k['bytes']} ({k['mode']}) "
            f"| {bpt(k['bytes'], M)} "
            f"| {a['bytes']} ({a['mode']}) | {bpt(a['bytes'], M)} | {st} | {lab} "
            f"| {r['labels']['bytes']} ({r['labels']['model']}) "
            f"| {r['face_order']['bytes']}{' (key)' if r['face_order']['keyed'] else ''} "
            f"| {r['keep_shuffled']} "
            f"| {r['log2_factorial_bytes']:.0f} | {d.get('q1', '–')} | {d.get('estimate') or '–'} "
            f"| {bpt(d.get('estimate'), M)} | {d.get('orders_kept', '–')} |"
        )
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fixtures", nargs="*", default=None, help=f"subset of {list(FIXTURES)}")
    ap.add_argument("--out", default=str(RESULTS / "connectivity"), help="output prefix (.json, .md)")
    ap.add_argument("--corpus", default=None, help="a folder of sequences: adds each one's first frame")
    args = ap.parse_args(argv)
    names = args.fixtures if args.fixtures is not None else list(FIXTURES)
    if args.corpus:
        for d in sorted(p for p in Path(args.corpus).iterdir() if p.is_dir()):
            first = sorted(d.glob("*.obj"))[:1]
            if first:
                FIXTURES[f"corpus {d.name}"] = lambda f=first[0]: _first_frame(f)
                names.append(f"corpus {d.name}")
    rows = []
    for name in names:
        try:
            faces, n, V = FIXTURES[name]()
        except (FileNotFoundError, OSError, ValueError) as exc:
            print(f"{name}: skipped ({exc})")
            continue
        rows.append(measure(name, faces, n, V))
        print(table(rows[-1:]).splitlines()[-1], flush=True)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps(rows, indent=1, default=int) + "\n")
    out.with_suffix(".md").write_text(table(rows))
    print(table(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
