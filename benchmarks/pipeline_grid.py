"""KG error of the method over a grid of S (clusters), K (segments) and compression factor.

Studies (``--study``):

* ``grid`` (default): S x K x factor on each sequence; also the *crack ratio*: mean vertex error on
  segment-boundary vertices (a vertex with an edge into another segment of its cluster) divided by the
  mean error on interior vertices. The analysis and bases are computed once per (S, K) and reused for
  every factor (the factor only changes the truncation).
* ``choices``: the design choices at S=3, K=8, factor 90 (and 95): feature scaling (log1p / robust /
  none), temporal clusters (contiguous / k-means), truncation scope (cluster / global) and mode
  (scalar / vector).
* ``cap``: ``max_segment_vertices`` in {250, 500, 1000, 2000}: seconds to build every basis, KG error.
* ``shared``: per-cluster vs one shared segmentation (``Params.shared_segments``) at S = 3, 5, K = 8,
  factor 90: KG error and seconds to build the bases.
* ``figure``: one cow frame rendered headless (open3d, Xvfb): the original, then reconstructions with
  1 and 20 segments (cap lifted) at factors 95 and 99, coloured by segment ->
  ``benchmarks/results/crack_cow.png``.

Run from the project root (real data in ../shared/data)::

    .venv/bin/python benchmarks/pipeline_grid.py                    # grid on horse-gallop and cow
    .venv/bin/python benchmarks/pipeline_grid.py --study choices
    .venv/bin/python benchmarks/pipeline_grid.py --study cap
    .venv/bin/python benchmarks/pipeline_grid.py --sequences cow -S 1 3 --cap 4000 --tag cow_uncapped
    .venv/bin/python benchmarks/pipeline_grid.py --study shared
    .venv/bin/python benchmarks/pipeline_grid.py --study figure

Prints markdown tables and writes JSON to ``benchmarks/results/pipeline_<study>.json``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from meshlab_motion import exchange, gft, method, metrics  # noqa: E402

DATA = ROOT / ".." / "shared" / "data"
RESULTS = ROOT / "benchmarks" / "results"


def boundary_mask(faces: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """(N,) bool: vertices with an edge to a vertex of another segment."""
    E = gft.mesh_edges(faces)
    cut = labels[E[:, 0]] != labels[E[:, 1]]
    m = np.zeros(labels.shape[0], dtype=bool)
    m[E[cut].ravel()] = True
    return m


def crack_ratio(anim, analysis, frames_hat) -> float:
    """Mean vertex error on segment-boundary vertices / mean error on interior vertices."""
    ve = metrics.vertex_error(anim.frames, frames_hat)
    b_sum = i_sum = 0.0
    b_n = i_n = 0
    for c in range(analysis.n_clusters):
        J = analysis.cluster_frames(c)
        m = boundary_mask(anim.faces, analysis.segment_labels[c])
        b_sum += float(ve[J][:, m].sum())
        i_sum += float(ve[J][:, ~m].sum())
        b_n += len(J) * int(m.sum())
        i_n += len(J) * int((~m).sum())
    if b_n == 0 or i_n == 0 or i_sum == 0:
        return float("nan")
    return (b_sum / b_n) / (i_sum / i_n)


def evaluate(anim, params: method.Params, factors, *, crack: bool = True) -> list[dict]:
    """Analyse once, then truncate at every factor; one row per factor."""
    t = time.perf_counter()
    analysis = method.analyse(anim, params)
    t_an = time.perf_counter() - t
    t = time.perf_counter()
    bases = method.bases_for(anim.faces, analysis)
    t_b = time.perf_counter() - t
    coeffs = method.transform(anim.frames, analysis, bases)
    sizes = [s for c in analysis.segment_sizes() for s in c]
    rows = []
    for f in factors:
        kept, _ = method.truncate(coeffs, f, scope=params.truncation_scope, mode=params.truncation_mode)
        rec = method.reconstruct(kept, analysis, bases, anim.n_vertices)
        rows.append(
            {
                "S": params.clusters,
                "K": params.segments,
                "factor": f,
                "kg_error": metrics.kg_error(anim.frames, rec),
                "max_error": metrics.max_error(anim.frames, rec),
                "crack_ratio": crack_ratio(anim, analysis, rec) if crack else None,
                "clusters": [len(c) for c in analysis.clusters()],
                "segments_per_cluster": [len(c) for c in analysis.segment_sizes()],
                "segment_size_min": int(min(sizes)),
                "segment_size_max": int(max(sizes)),
                "seconds_analysis": round(t_an, 3),
                "seconds_bases": round(t_b, 3),
            }
        )
    return rows


def load(name: str, frames=None):
    path = DATA / name
    if not path.is_dir():
        sys.exit(f"real data {name!r} not found at {path} (run from the project root)")
    return exchange.load_sequence(path, frames=frames)


def study_grid(args) -> dict:
    out = {}
    for name in args.sequences:
        anim = load(name)
        rows = []
        for S in args.S:
            for K in args.K:
                p = method.Params(clusters=S, segments=K, max_segment_vertices=args.cap)
                rows += evaluate(anim, p, args.factors)
                print(f"  {name} S={S} K={K} done", file=sys.stderr)
        out[name] = rows
        print(
            f"\n### {name} ({anim.n_frames} frames, {anim.n_vertices} vertices, "
            f"max_segment_vertices={args.cap}): KG error (%)\n"
        )
        print("| S | K | " + " | ".join(f"{f:g}%" for f in args.factors) + " | segments/cluster |")
        print("|---|---|" + "---|" * len(args.factors) + "---|")
        for S in args.S:
            for K in args.K:
                r = [x for x in rows if x["S"] == S and x["K"] == K]
                segs = "/".join(map(str, r[0]["segments_per_cluster"]))
                print(f"| {S} | {K} | " + " | ".join(f"{x['kg_error']:.3f}" for x in r) + f" | {segs} |")
        print(f"\n{name}: crack ratio (mean error on segment-boundary vertices / interior), S=3\n")
        print("| K | " + " | ".join(f"{f:g}%" for f in args.factors) + " |")
        print("|---|" + "---|" * len(args.factors))
        for K in args.K:
            r = [x for x in rows if x["S"] == (3 if 3 in args.S else args.S[0]) and x["K"] == K]
            print(f"| {K} | " + " | ".join(f"{x['crack_ratio']:.2f}" for x in r) + " |")
    return out


def study_choices(args) -> dict:
    base = method.Params(clusters=3, segments=8)
    variants = {
        "default (log1p, contiguous, cluster, scalar)": base,
        "scaling=robust": replace(base, scaling="robust"),
        "scaling=none": replace(base, scaling="none"),
        "temporal=kmeans": replace(base, contiguous=False),
        "temporal=kmeans, scaling=robust": replace(base, contiguous=False, scaling="robust"),
        "temporal=kmeans, scaling=none": replace(base, contiguous=False, scaling="none"),
        "truncation scope=global": replace(base, truncation_scope="global"),
        "truncation mode=vector": replace(base, truncation_mode="vector"),
    }
    factors = [90.0, 95.0]
    out = {}
    for name in args.sequences:
        anim = load(name)
        rows = []
        for label, p in variants.items():
            for r in evaluate(anim, p, factors, crack=False):
                r["variant"] = label
                rows.append(r)
        out[name] = rows
        print(f"\n### {name}: design choices at S=3, K=8 (KG error %)\n")
        print("| variant | 90% | 95% | cluster sizes (frames) |")
        print("|---|---|---|---|")
        for label in variants:
            r = [x for x in rows if x["variant"] == label]
            print(f"| {label} | {r[0]['kg_error']:.3f} | {r[1]['kg_error']:.3f} | {r[0]['clusters']} |")
    return out


def study_cap(args) -> dict:
    out = {}
    for name in args.sequences:
        anim = load(name)
        rows = []
        for cap in (250, 500, 1000, 2000):
            p = method.Params(clusters=3, segments=8, max_segment_vertices=cap)
            for r in evaluate(anim, p, [90.0, 95.0], crack=False):
                r["cap"] = cap
                rows.append(r)
        out[name] = rows
        print(f"\n### {name}: segment size cap at S=3, K=8\n")
        print("| max_segment_vertices | segments/cluster | largest | bases s | KG 90% | KG 95% |")
        print("|---|---|---|---|---|---|")
        for cap in (250, 500, 1000, 2000):
            r = [x for x in rows if x["cap"] == cap]
            segs = "/".join(map(str, r[0]["segments_per_cluster"]))
            print(
                f"| {cap} | {segs} | {r[0]['segment_size_max']} | {r[0]['seconds_bases']:.2f} | "
                f"{r[0]['kg_error']:.3f} | {r[1]['kg_error']:.3f} |"
            )
    return out


def study_shared(args) -> dict:
    out = {}
    print("\n### per-cluster vs shared segmentation, K=8, factor 90\n")
    print("| sequence | S | per-cluster KG % | bases s | shared KG % | bases s |")
    print("|---|---|---|---|---|---|")
    for name in args.sequences:
        anim = load(name)
        rows = []
        for S in (3, 5):
            pair = []
            for shared in (False, True):
                p = method.Params(clusters=S, segments=8, shared_segments=shared)
                (r,) = evaluate(anim, p, [90.0], crack=False)
                r["shared_segments"] = shared
                rows.append(r)
                pair.append(r)
            print(
                f"| {name} | {S} | {pair[0]['kg_error']:.3f} | {pair[0]['seconds_bases']:.2f} | "
                f"{pair[1]['kg_error']:.3f} | {pair[1]['seconds_bases']:.2f} |"
            )
        out[name] = rows
    return out


def study_figure(args) -> dict:
    import imageio.v2 as imageio

    from meshlab_motion.vis import colormap, render

    anim = load("cow")
    f = 100
    cam = render.layout(
        anim.frames[f : f + 1], None, anim.faces, width=360, height=300, show="original"
    ).camera
    panels = [("original", anim.frames[f], np.full((anim.n_vertices, 3), 0.7))]
    rows = []
    for K, factor in ((1, 95.0), (20, 95.0), (1, 99.0), (20, 99.0)):
        p = method.Params(clusters=1, segments=K, factor=factor, max_segment_vertices=4000)
        r = method.run(anim, p)
        lab = r.analysis.segment_labels[0]
        panels.append((f"K={K}, {factor:g}%", r.frames[f], colormap.categorical(lab)))
        rows.append(
            {"K": K, "factor": factor, "segments": int(lab.max()) + 1, "kg_error": r.report["kg_error"]}
        )
    images = []
    for _, verts, cols in panels:
        images.append(render.render_meshes(verts[None], anim.faces, cols[None], cam)[0])
    path = RESULTS / "crack_cow.png"
    RESULTS.mkdir(parents=True, exist_ok=True)
    imageio.imwrite(path, np.concatenate(images, axis=1))
    print(f"\n{path.relative_to(ROOT)}: frame {f + 1} of cow; panels: " + ", ".join(p[0] for p in panels))
    for r in rows:
        print(f"  K={r['K']} factor {r['factor']:g}%: {r['segments']} segments, KG {r['kg_error']:.3f} %")
    return {"cow": rows, "image": str(path.relative_to(ROOT))}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--study", choices=("grid", "choices", "cap", "shared", "figure"), default="grid")
    ap.add_argument("--sequences", nargs="+", default=["horse-gallop", "cow"])
    ap.add_argument("-S", type=int, nargs="+", default=[1, 2, 3, 5])
    ap.add_argument("-K", type=int, nargs="+", default=[1, 4, 8, 16, 20])
    ap.add_argument("--factors", type=float, nargs="+", default=[50.0, 80.0, 90.0, 95.0, 99.0])
    ap.add_argument(
        "--cap",
        type=int,
        default=method.DEFAULT_MAX_SEGMENT_VERTICES,
        help="max_segment_vertices (grid study); 4000 leaves cow's k-means segments unsplit",
    )
    ap.add_argument("--tag", default="", help="suffix of the JSON file name")
    args = ap.parse_args(argv)
    t = time.perf_counter()
    studies = {
        "grid": study_grid,
        "choices": study_choices,
        "cap": study_cap,
        "shared": study_shared,
        "figure": study_figure,
    }
    res = studies[args.study](args)
    RESULTS.mkdir(parents=True, exist_ok=True)
    path = RESULTS / f"pipeline_{args.study}{'_' + args.tag if args.tag else ''}.json"
    payload = {"study": args.study, "argv": sys.argv[1:], "seconds": round(time.perf_counter() - t, 1), **res}
    path.write_text(json.dumps(payload, indent=1))
    print(f"\nwrote {path.relative_to(ROOT)} ({payload['seconds']} s)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
