"""Rate–distortion benchmark: meshlab-motion's codec against Draco per frame and a PCA codec.

Usage (from the project root)::

    .venv/bin/python benchmarks/rd.py [--sequences sample horse cow] [--quick] [--out benchmarks/results]

For every sequence it writes ``rd_<seq>.md`` and ``rd_<seq>.json`` (every setting of every codec:
bytes, bpvf, KG error, encode and decode wall-clock seconds), and ``rd.png`` (KG error against bpvf,
log-log, one panel per sequence) plus ``rd_summary.md`` (bpvf of each codec at KG 0.1/0.2/0.5/1 %
interpolated in log-log on each codec's Pareto front, the ratios against the issue's targets, and
the absolute targets as pass/fail lines).

Every codec is judged the same way, in the input files' vertex order and vertex count ``N0``:

* bpvf = 8 × (every byte of the file(s)) / (frames × N0);
* KG error = ``metrics.kg_error(original, decoded)``, cross-checked against an independent
  implementation (``baselines.kg_independent``); the run stops if they disagree.

Sequences missing on this machine are skipped with a message.
"""

from __future__ import annotations

import argparse
import atexit
import json
import os
import platform
import shutil
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))

import baselines as bl  # noqa: E402

SEQUENCES = {
    "sample": None,  # resolved by _sample_dir(): the bundled sample in samples/
    "horse": ROOT / ".." / "shared" / "data" / "horse-gallop",
    "cow": ROOT / ".." / "shared" / "data" / "cow",
}
KG_LEVELS = (0.1, 0.2, 0.5, 1.0)
#: issue 17's goals: at most 1/8 of Draco's bpvf and 1/2 of the PCA baseline's, at every KG level
RATIO_TARGETS = {"draco": 1 / 8, "pca": 1 / 2, "famc": 2 / 3}  # FAMC: at KG 0.5 and 0.2 % (issue 17)
FAMC_GOAL_KG = (0.2, 0.5)
#: issue 17's absolute goals, KG % at most at bpvf at most: horse-gallop keeping the face order (1.0
#: with --face-order any, see ABSOLUTE_TARGETS_ANY), cow with the defaults
ABSOLUTE_TARGETS = {"horse": (0.2, 1.25), "cow": (0.5, 1.5)}
ABSOLUTE_TARGETS_ANY = {"horse": (0.2, 1.0)}
CODEC_LABELS = {"ours": "meshlab-motion (compress -o defaults)",
                "ours_block": "meshlab-motion, one block (--fragment-frames 1000000)",
                "ours_any": "meshlab-motion, --face-order any",
                "draco": "Draco per frame", "pca": "PCA + Draco mesh",
                "famc": "MPEG-4 FAMC (openFAMC) + SC3DMC first frame"}
#: What is benchmarked of our codec, the same on every sequence: ``(Params keywords, EncodeOptions
#: keywords)``. ``ours`` is what ``meshlab-motion compress -o`` does by default (the codec's
#: ``RECOMMENDED_PARAMS`` with ``choose="auto"`` and, where the revision has them, ``FILE_DEFAULTS``
#: (``motion="auto"``, ``max_frame_kg="short"``), default options otherwise: fragments of
#: ``DEFAULT_FRAGMENT_FRAMES``, the face order kept); ``ours_block`` codes the sequence as one fragment
#: (what fragments cost); ``ours_any`` lets the connectivity coder reorder faces (what keeping the order
#: costs). A variant the revision under test
#: cannot run (no ``face_order`` before format version 3) is left out with a message.
REC_FALLBACK = {"clusters": 1, "segments": 1, "max_segment_vertices": 1000}
OURS_OPTIONS = {"ours": {}, "ours_block": {"fragment_frames": 1_000_000}, "ours_any": {"face_order": "any"}}
OURS_VARIANTS = tuple(OURS_OPTIONS)


def ours_variants() -> dict:
    """``{variant: (params keywords, options keywords)}`` with the codec's own ``RECOMMENDED_PARAMS``."""
    import meshlab_motion.codec as codec

    rec = dict(getattr(codec, "RECOMMENDED_PARAMS", None) or REC_FALLBACK)
    # compress -o chooses the piece size by a pilot's measured bytes (--choose auto) where the codec can
    fields = getattr(codec.EncodeOptions, "__dataclass_fields__", {})
    auto = {"choose": "auto"} if "choose" in fields else {}
    # and compress -o's file defaults where the revision has them (codec.options.FILE_DEFAULTS: motion
    # compensation chosen by a cheap test and a pilot, every frame of a short sequence bounded)
    file_defaults = getattr(codec.options, "FILE_DEFAULTS", None)
    if file_defaults is not None:
        auto.update(file_defaults)
    elif "motion" in fields and getattr(codec.options, "DEFAULT_FILE_MOTION", "off") == "auto":
        auto["motion"] = "auto"
    return {name: (rec, auto | opts) for name, opts in OURS_OPTIONS.items()}


FULL = {
    "draco_bits": list(range(6, 15)),  # 6 and 7 below the issue's 8..14, so KG 1 % is covered
    "pca_bits": [8, 9, 10, 11, 12, 13, 14],
    "pca_k": [1, 2, 4, 8, 12, 16, 24, 32, 48, 64, 96, 128],
    "pca_weight_bits": [11],
}
QUICK = {
    "draco_bits": [8, 11, 14],
    "pca_bits": [10, 12],
    "pca_k": [4, 16, 32],
    "pca_weight_bits": [10],
}


# ------------------------------------------------------------------------------------- sequences


def _sample_dir() -> Path | None:
    samples = ROOT / "samples"
    if not samples.is_dir():
        return None
    if any(samples.glob("*.obj")):
        return samples
    dirs = sorted(d for d in samples.iterdir() if d.is_dir() and any(d.glob("*.obj")))
    return dirs[0] if dirs else None


def sequence_path(name: str) -> Path | None:
    """Folder of a benchmark sequence, or None when it is not on this machine."""
    if name == "sample":
        return _sample_dir()
    path = SEQUENCES[name].resolve()
    return path if path.is_dir() else None


def load_reference(path: Path):
    """Read a sequence with the package's loader.

    Returns
    -------
    anim : Animation (cleaned, as the codec receives it)
    original : (F, N0, 3) float64 array, the input files' positions in their vertex order
    faces : (M0, 3) int64 array, the input files' triangles
    """
    try:
        from meshlab_motion.exchange import load_sequence
    except ImportError:  # a revision from before the io.py split (--codec-rev)
        from meshlab_motion.io import load_sequence
    from meshlab_motion.sequence import restore_input_order

    anim = load_sequence(path)
    original = restore_input_order(anim.frames, anim.cleaning)
    return anim, original, np.asarray(anim.cleaning.original_faces, dtype=np.int64)


def kg_checked(original: np.ndarray, decoded: np.ndarray) -> tuple[float, float]:
    """KG error (percent) by the package's metric, and by the independent implementation."""
    from meshlab_motion.metrics import kg_error

    a = kg_error(original, decoded)
    b = bl.kg_independent(original, decoded)
    if not np.isclose(a, b, rtol=1e-9, atol=1e-12):
        raise RuntimeError(f"KG cross-check failed: metrics.kg_error={a!r}, independent={b!r}")
    return a, b


def _point(codec, setting, n_bytes, shape, kg, kg_check, encode_s, decode_s, **extra) -> dict:
    n_frames, n_vertices = shape[:2]
    return {
        "codec": codec, "setting": setting, "bytes": int(n_bytes),
        "bpvf": 8.0 * n_bytes / (n_frames * n_vertices), "kg": kg, "kg_independent": kg_check,
        "encode_s": encode_s, "decode_s": decode_s, **extra,
    }


# ---------------------------------------------------------------------------------------- codecs


def run_draco(original, faces, grid, log) -> list[dict]:
    points = []
    for q in grid["draco_bits"]:
        r = bl.draco_run(original, faces, q)
        kg, kg2 = kg_checked(original, r.decoded)
        points.append(_point("draco", f"q={q} cl={r.compression_level}", r.n_bytes, original.shape,
                             kg, kg2, r.encode_s, r.decode_s, quantization_bits=q))
        log(f"  draco q={q:2d}: {points[-1]['bpvf']:7.3f} bpvf  KG {kg:.4f} %")
    return points


def run_pca(original, faces, grid, log) -> list[dict]:
    points = []
    n_frames = original.shape[0]
    ks = sorted({min(k, n_frames) for k in grid["pca_k"]})
    for bits in grid["pca_bits"]:
        t0 = time.perf_counter()
        prep = bl.pca_prepare(original, faces, bits)
        prep_s = time.perf_counter() - t0
        useful = bl.pca_useful_components(prep)  # beyond it the basis quantizes to zeros
        for k in sorted({k for k in ks if k < useful} | {useful}):
            for wb in grid["pca_weight_bits"]:
                t0 = time.perf_counter()
                enc = bl.pca_encode(original, faces, k, bits, wb, prepared=prep)
                enc_s = time.perf_counter() - t0 + prep_s
                t0 = time.perf_counter()
                dec, _ = bl.pca_decode(enc.data)
                dec_s = time.perf_counter() - t0
                out = np.empty_like(dec)
                out[:, enc.order] = dec
                kg, kg2 = kg_checked(original, out)
                points.append(_point("pca", f"k={k} bits={bits} wbits={wb}", len(enc.data), original.shape,
                                     kg, kg2, enc_s, dec_s, k=k, bits=bits, weight_bits=wb,
                                     sections=enc.sections))
        best = min((p for p in points if p["bits"] == bits), key=lambda p: p["kg"])
        log(f"  pca bits={bits}: best KG {best['kg']:.4f} % at {best['bpvf']:.3f} bpvf ({best['setting']})")
    return points


def ours_settings(name: str, quick: bool) -> list[dict]:
    """The codec settings swept (``EncodeOptions`` keywords besides the variant's).

    The codec's own rate control at the issue's KG levels (``--target-kg 0.1/0.2/0.5``: what a user
    runs), and ``quality`` (step ``bbox_diagonal * 2**-quality``) points that draw the front between and
    beyond them. On a sequence with an absolute target, also its bpvf as ``target_bpvf``.
    """
    qualities = [7, 11] if quick else [6, 8, 10, 12]
    settings = [{"target_kg": kg} for kg in (0.1, 0.2, 0.5)] + [{"quality": float(q)} for q in qualities]
    if name in ABSOLUTE_TARGETS:
        settings.append({"target_bpvf": ABSOLUTE_TARGETS[name][1]})
    return settings


def _params_class():
    """``Params`` of the codec revision under test (``method.py``; ``pipeline.py`` before the rename)."""
    try:
        from meshlab_motion.method import Params
    except ImportError:  # a revision from before the method/pipeline split
        from meshlab_motion.pipeline import Params
    return Params


def encode(anim, params, kw: dict) -> bytes:
    """``encode_animation`` with ``kw`` as the revision under test takes them (``EncodeOptions`` where it
    has them, keywords before)."""
    from meshlab_motion import codec

    if hasattr(codec, "EncodeOptions"):
        return codec.encode_animation(anim, params, codec.EncodeOptions(**kw), return_report=True)
    return codec.encode_animation(anim, params, return_report=True, **kw)


def run_ours(anim, original, settings, log, *, codec: str = "ours", params_kw=None,
             repeats: int = 1) -> list[dict]:
    from meshlab_motion.codec import decode_bytes, file_info
    Params = _params_class()
    from meshlab_motion.sequence import restore_input_order

    params_kw = dict(params_kw or {})
    params = Params(**params_kw)
    points = []
    for kw in settings:
        enc_t, dec_t = [], []
        for _ in range(repeats):
            t0 = time.perf_counter()
            data, rep = encode(anim, params, kw)
            enc_t.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            dec = decode_bytes(data)
            dec_t.append(time.perf_counter() - t0)
        frames = np.asarray(dec.animation.frames, dtype=np.float64)
        if frames.shape != original.shape:
            frames = restore_input_order(frames, dec.animation.cleaning)
        kg, kg2 = kg_checked(original, frames)
        setting = " ".join(f"{k}={v:g}" if isinstance(v, (int, float)) else f"{k}={v}" for k, v in kw.items())
        # bytes by what they code (connectivity, temporal bases, coefficients, ... summed over the
        # fragments), the container's own bytes as the rest
        container = {s["name"]: s["length"] for s in file_info(data)["sections"]}
        sections = dict(rep.get("bytes_by_section") or container)
        sections["container"] = len(data) - sum(sections.values())
        points.append(_point(codec, setting, len(data), original.shape, kg, kg2,
                             statistics.median(enc_t), statistics.median(dec_t), sections=sections,
                             params=params_kw, **kw))
        log(f"  {codec} {setting}: {points[-1]['bpvf']:7.3f} bpvf  KG {kg:.4f} %  "
            f"enc {points[-1]['encode_s']:.2f} s  dec {points[-1]['decode_s']:.2f} s")
    return points


def speed_ours(anim, repeats: int, log) -> dict:
    """Median wall-clock encode / decode time of the codec at its default quality."""
    from meshlab_motion.codec import DEFAULT_QUALITY, decode_bytes
    Params = _params_class()

    enc_t, dec_t = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        data, _ = encode(anim, Params(**ours_variants()["ours"][0]), {"quality": DEFAULT_QUALITY})
        enc_t.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        decode_bytes(data)
        dec_t.append(time.perf_counter() - t0)
    out = {"quality": DEFAULT_QUALITY, "runs": repeats, "encode_s": statistics.median(enc_t),
           "decode_s": statistics.median(dec_t), "encode_runs": enc_t, "decode_runs": dec_t,
           "load_average_1min": os.getloadavg()[0], "cpus": os.cpu_count()}
    log(f"  ours speed at quality={DEFAULT_QUALITY:g}: encode {out['encode_s']:.2f} s, decode "
        f"{out['decode_s']:.2f} s (median of {repeats})")
    return out


# -------------------------------------------------------------------------------------- analysis


def pareto_front(points: list[dict]) -> list[dict]:
    """The points no other point beats on both bpvf and KG, by increasing bpvf (decreasing KG)."""
    front, best = [], np.inf
    for p in sorted(points, key=lambda p: (p["bpvf"], p["kg"])):
        if p["kg"] < best:
            front.append(p)
            best = p["kg"]
    return front


def bpvf_at_kg(front: list[dict], kg: float) -> float | None:
    """bpvf needed for KG error ``kg``, interpolated in log-log on a Pareto front (None: not covered)."""
    if not front:
        return None
    r = np.log([p["bpvf"] for p in front])
    d = np.log([p["kg"] for p in front])  # decreasing along the front
    x = np.log(kg)
    if x > d[0] or x < d[-1]:
        return None
    i = int(np.searchsorted(-d, -x))  # first index with d[i] <= x
    if d[i] == x or i == 0:
        return float(np.exp(r[i]))
    t = (d[i - 1] - x) / (d[i - 1] - d[i])
    return float(np.exp(r[i - 1] + t * (r[i] - r[i - 1])))


def compare(points: list[dict]) -> list[dict]:
    fronts = {c: pareto_front([p for p in points if p["codec"] == c]) for c in CODEC_LABELS}
    rows = []
    for kg in KG_LEVELS:
        row = {"kg": kg} | {c: bpvf_at_kg(fronts[c], kg) for c in CODEC_LABELS}
        for mine in OURS_VARIANTS:
            for other, target in RATIO_TARGETS.items():
                if row[mine] is not None and row[other] is not None:
                    ratio = row[mine] / row[other]
                    row[f"{mine}/{other}"] = ratio
                    # FAMC's goal is at KG 0.5 and 0.2 % only: elsewhere the ratio is shown without a verdict
                    judged = other != "famc" or kg in FAMC_GOAL_KG
                    row[f"{mine}/{other} pass"] = bool(ratio <= target) if judged else None
                else:
                    row[f"{mine}/{other}"] = None
                    row[f"{mine}/{other} pass"] = None
        rows.append(row)
    return rows


def absolute_target(name: str, points: list[dict], codec: str = "ours") -> dict | None:
    table = ABSOLUTE_TARGETS_ANY if codec == "ours_any" else ABSOLUTE_TARGETS
    if name not in table:
        return None
    kg_max, bpvf_max = table[name]
    ours = [p for p in points if p["codec"] == codec]
    if not ours:
        return {"kg_max": kg_max, "bpvf_max": bpvf_max, "pass": None, "note": "codec not run"}
    meeting = [p for p in ours if p["kg"] <= kg_max and p["bpvf"] <= bpvf_max]
    at_kg = bpvf_at_kg(pareto_front(ours), kg_max)
    return {
        "codec": codec, "kg_max": kg_max, "bpvf_max": bpvf_max, "pass": bool(meeting),
        "files_meeting": [p["setting"] for p in meeting], "ours_bpvf_at_kg_max": at_kg,
    }


# --------------------------------------------------------------------------------------- reports


def _fmt(v, spec=".3f"):
    return "—" if v is None else format(v, spec)


def markdown_sequence(name: str, info: dict, points: list[dict], rows: list[dict], target, checks,
                      speed=None) -> str:
    lines = [
        f"# Rate–distortion: {name}",
        "",
        f"`{info['path']}`: {info['frames']} frames × {info['vertices']} vertices × {info['faces']} "
        f"triangles (input files). bpvf = 8·bytes / (frames × vertices); KG in percent.",
        "",
        "| codec | setting | bytes | bpvf | KG % | encode s | decode s | on front |",
        "|---|---|---:|---:|---:|---:|---:|:---:|",
    ]
    for codec in CODEC_LABELS:
        mine = [p for p in points if p["codec"] == codec]
        front = {id(p) for p in pareto_front(mine)}
        for p in sorted(mine, key=lambda p: p["bpvf"]):
            lines.append(
                f"| {CODEC_LABELS[codec]} | {p['setting']} | {p['bytes']} | {p['bpvf']:.3f} | "
                f"{p['kg']:.4f} | {p['encode_s']:.2f} | {p['decode_s']:.2f} | "
                f"{'✓' if id(p) in front else ''} |"
            )
    lines += ["", comparison_table(rows)]
    for t in target or []:
        lines += ["", absolute_line(name, t)]
    if speed:
        lines += ["", speed_line(name, speed)]
    if checks:
        lines += ["", "Draco vertex-order check (frame 1: normal decode vs `preserve_order` decode):", "",
                  "| bits | exact match | same triangles | coincident quantized vertices | max nn distance |",
                  "|---:|:---:|:---:|---:|---:|"]
        for c in checks:
            lines.append(f"| {c['quantization_bits']} | {c['exact_match']} | {c['same_faces']} | "
                         f"{c.get('coincident_quantized_vertices', '—')} | {c['max_nn_distance']:.3g} |")
    return "\n".join(lines) + "\n"


def comparison_table(rows: list[dict]) -> str:
    """bpvf of every codec at each KG level and the ratios of our variants to Draco and PCA."""
    short = {"ours": "ours", "ours_block": "one block", "ours_any": "any order"}
    # FAMC's columns only where its binaries were run (benchmarks/famc.py, --famc)
    others = ("draco", "pca") + (("famc",) if any(r.get("famc") is not None for r in rows) else ())
    names = {"draco": "Draco", "pca": "PCA", "famc": "FAMC"}
    heads = [f"{short[v]} bpvf" for v in OURS_VARIANTS] + [f"{names[o]} bpvf" for o in others]
    heads += [f"{short[v]}/{o} (≤ {RATIO_TARGETS[o]:.3g})" for v in OURS_VARIANTS for o in others]
    lines = ["| KG % | " + " | ".join(heads) + " |", "|---:|" + "---:|" * len(heads)]

    def ratio(row, mine, other):
        v, ok = row.get(f"{mine}/{other}"), row.get(f"{mine}/{other} pass")
        return "—" if v is None else f"{v:.3f}" + ("" if ok is None else f" {'pass' if ok else 'FAIL'}")

    for row in rows:
        cells = [_fmt(row.get(v)) for v in OURS_VARIANTS] + [_fmt(row.get(o)) for o in others]
        cells += [ratio(row, v, o) for v in OURS_VARIANTS for o in others]
        lines.append(f"| {row['kg']:g} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def absolute_line(name: str, t: dict) -> str:
    verdict = {True: "PASS", False: "FAIL", None: "not measured"}[t["pass"]]
    at = t.get("ours_bpvf_at_kg_max")
    extra = f" (ours needs {at:.3f} bpvf for KG {t['kg_max']} %)" if at is not None else ""
    who = CODEC_LABELS[t.get("codec", "ours")]
    return f"Target {name} ({who}): KG ≤ {t['kg_max']} % at ≤ {t['bpvf_max']} bpvf: **{verdict}**{extra}"


def breakdown_table(res: dict) -> str | None:
    """Where our codec's bytes go (bpvf by section) at its rate-control settings and default quality."""
    info = res["info"]
    scale = 8.0 / (info["frames"] * info["vertices"])
    chosen = []
    for codec in OURS_VARIANTS:
        ours = [p for p in res["points"] if p["codec"] == codec and "sections" in p]
        chosen += [p for p in ours if "target_kg" in p or "target_bpvf" in p] or ours[len(ours) // 2:][:1]
    if not chosen:
        return None
    names = ["connectivity", "labels", "shapes", "temporal", "index", "coefficients"]
    lines = ["| codec | setting | KG % | bpvf | " + " | ".join(names) + " | other |",
             "|---|---|---:|---:|" + "---:|" * (len(names) + 1)]
    for p in chosen:
        sec = p["sections"]
        other = sum(v for k, v in sec.items() if k not in names)
        cells = " | ".join(f"{scale * sec.get(n, 0):.3f}" for n in names)
        lines.append(f"| {CODEC_LABELS[p['codec']]} | {p['setting']} | {p['kg']:.3f} | {p['bpvf']:.3f} | "
                     f"{cells} | {scale * other:.3f} |")
    mesh = [p for p in res["points"] if p["codec"] == "pca" and "sections" in p]
    if mesh:
        low = min(mesh, key=lambda p: p["bits"])
        lines += ["", f"For comparison, Draco codes this connectivity together with the mean shape at "
                  f"{low['bits']} bits in {low['sections']['mesh']} bytes "
                  f"({scale * low['sections']['mesh']:.3f} bpvf; PCA's `mesh` section)."]
    return "\n".join(lines)


def speed_line(name: str, speed: dict) -> str:
    line = (f"Speed of our codec on {name} at quality {speed['quality']:g} (median of {speed['runs']}): "
            f"encode {speed['encode_s']:.2f} s, decode {speed['decode_s']:.2f} s")
    if "load_average_1min" in speed:
        line += f" [load average {speed['load_average_1min']:.1f} on {speed['cpus']} CPUs]"
    if name == "horse":
        ok_e, ok_d = speed["encode_s"] < 15.0, speed["decode_s"] < 3.0
        line += (f" — targets encode < 15 s **{'PASS' if ok_e else 'FAIL'}**, decode < 3 s "
                 f"**{'PASS' if ok_d else 'FAIL'}**")
    return line


def plot(results: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(results)
    fig, axes = plt.subplots(1, len(names), figsize=(5.2 * len(names), 4.4), squeeze=False)
    style = {"ours": ("tab:red", "o"), "ours_block": ("tab:orange", "D"), "ours_any": ("tab:purple", "v"),
             "draco": ("tab:blue", "s"), "pca": ("tab:green", "^"), "famc": ("tab:brown", "P")}
    for ax, name in zip(axes[0], names, strict=True):
        pts = results[name]["points"]
        for codec, (color, marker) in style.items():
            mine = [p for p in pts if p["codec"] == codec]
            if not mine:
                continue
            ax.scatter([p["bpvf"] for p in mine], [p["kg"] for p in mine], s=9, color=color, alpha=0.3,
                       marker=marker, linewidths=0)
            front = pareto_front(mine)
            ax.plot([p["bpvf"] for p in front], [p["kg"] for p in front], color=color, marker=marker,
                    ms=4, label=CODEC_LABELS[codec])
        if name in ABSOLUTE_TARGETS:
            kg_max, bpvf_max = ABSOLUTE_TARGETS[name]
            ax.plot([bpvf_max], [kg_max], marker="*", color="k", ms=12, ls="none",
                    label=f"target (KG ≤ {kg_max}% at ≤ {bpvf_max} bpvf)")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_ylim(0.005, 50)
        ax.grid(True, which="both", alpha=0.3)
        info = results[name]["info"]
        ax.set_title(f"{name}: {info['frames']} frames × {info['vertices']} vertices")
        ax.set_xlabel("bits per vertex per frame (bpvf)")
        ax.set_ylabel("KG error (%)")
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


# ------------------------------------------------------------------------------------------ main


def run_famc_points(original, faces, famc_bins, quick: bool, log) -> tuple[list[dict], str]:
    """FAMC's points (``benchmarks/famc.py``) when its binaries are built, else none and the reason."""
    import famc

    if isinstance(famc_bins, str):
        log(f"  famc skipped: {famc_bins}")
        return [], f"skipped: {famc_bins}"
    return famc.run_famc(original, faces, famc.QUICK if quick else famc.FULL, log, bins=famc_bins), "run"


def famc_binaries_or_reason(where):
    """``famc.FamcBinaries`` for ``where`` (``--famc`` / ``$MESHLAB_MOTION_FAMC``), or why FAMC is skipped."""
    import famc

    try:
        return famc.famc_binaries(where)
    except famc.FamcUnavailable as exc:
        return str(exc)


def benchmark_sequence(name: str, path: Path, grid: dict, quick: bool, skip_ours: bool, log,
                       famc_bins="not requested") -> dict:
    t0 = time.perf_counter()
    anim, original, faces = load_reference(path)
    log(f"{name}: {original.shape[0]} frames × {original.shape[1]} vertices, loaded in "
        f"{time.perf_counter() - t0:.1f} s")
    info = {"path": os.path.relpath(path, ROOT),
            "frames": int(original.shape[0]), "vertices": int(original.shape[1]),
            "faces": int(faces.shape[0]), "cleaned_vertices": anim.n_vertices}
    checks = [bl.draco_order_check(original[0], faces, q) for q in (grid["draco_bits"][0], 11, 14)]
    points = run_draco(original, faces, grid, log)
    points += run_pca(original, faces, grid, log)
    famc_points, famc_status = run_famc_points(original, faces, famc_bins, quick, log)
    points += famc_points
    ours_status = "skipped (--skip-ours)"
    speed = None
    if not skip_ours:
        try:
            import meshlab_motion.codec as codec

            if not hasattr(codec, "encode_animation"):
                raise ImportError("meshlab_motion.codec has no encode_animation yet")
        except ImportError as exc:
            ours_status = f"not run: {exc}"
            log(f"  ours {ours_status}")
        else:
            for variant, (params_kw, options_kw) in ours_variants().items():
                # compress -o keeps the fixed parameters under a bpvf target (no pilot prices a size)
                settings = [
                    {k: v for k, v in (options_kw | kw).items() if k != "choose" or "target_bpvf" not in kw}
                    for kw in ours_settings(name, quick)
                ]
                try:
                    points += run_ours(anim, original, settings, log, codec=variant, params_kw=params_kw)
                except (TypeError, ValueError) as exc:  # an option this revision does not have
                    log(f"  {variant} not run: {exc}")
            ours_status = "run"
            speed = speed_ours(anim, 1 if quick else 3, log)
    rows = compare(points)
    target = [t for c in OURS_VARIANTS if (t := absolute_target(name, points, c)) is not None] or None
    return {"info": info, "points": points, "comparison": rows, "target": target,
            "draco_order_check": checks, "ours": ours_status, "famc": famc_status, "speed": speed}


def use_committed_package(rev: str) -> str:
    """Import ``meshlab_motion`` from a clean ``git archive`` of ``rev`` instead of the working tree."""
    import io
    import subprocess
    import tarfile
    import tempfile

    sha = subprocess.run(["git", "rev-parse", "--short", rev], cwd=ROOT, capture_output=True, text=True,
                         check=True).stdout.strip()
    blob = subprocess.run(["git", "archive", sha, "meshlab_motion"], cwd=ROOT, capture_output=True,
                          check=True).stdout
    where = Path(tempfile.mkdtemp(prefix=f"rd-{sha}-"))
    atexit.register(shutil.rmtree, where, ignore_errors=True)
    with tarfile.open(fileobj=io.BytesIO(blob)) as tar:
        tar.extractall(where, filter="data")
    sys.path.insert(0, str(where))
    import meshlab_motion

    if not Path(meshlab_motion.__file__).resolve().is_relative_to(where.resolve()):
        raise RuntimeError(f"meshlab_motion imported from {meshlab_motion.__file__}, not from {where}")
    codec_sha = subprocess.run(["git", "log", "-1", "--format=%h", sha, "--", "meshlab_motion/codec"],
                               cwd=ROOT, capture_output=True, text=True).stdout.strip()
    return (f"commit {sha}, codec last changed in {codec_sha} (`--codec-rev {rev}`: a clean "
            f"`git archive` of meshlab_motion/)")


def codec_revision() -> str:
    """Last commit touching ``meshlab_motion/codec`` and whether the working tree differs from it."""
    import subprocess

    def git(*a):
        return subprocess.run(["git", *a], cwd=ROOT, capture_output=True, text=True).stdout.strip()

    try:
        rev = git("log", "-1", "--format=%h %cI", "--", "meshlab_motion/codec")
        dirty = git("status", "--porcelain", "--", "meshlab_motion/codec", "meshlab_motion/method.py")
    except OSError:
        return "unknown (no git)"
    return f"{rev or 'uncommitted'}{' + uncommitted changes' if dirty else ''}"


def speed_report(args, revision: str, log) -> int:
    """``--speed-only``: median encode/decode time of our codec per sequence, to ``rd_speed.md/json``."""
    out = {}
    for name in args.sequences:
        path = sequence_path(name)
        if path is None:
            log(f"{name}: skipped, not on this machine")
            continue
        anim, _, _ = load_reference(path)
        log(f"{name}:")
        out[name] = speed_ours(anim, args.speed_only, log)
    if not out:
        return 1
    (args.out / "rd_speed.json").write_text(json.dumps({"package": revision} | out, indent=1) + "\n")
    rev_flag = f" --codec-rev {args.codec_rev}" if args.codec_rev else ""
    cmd = f"--sequences {' '.join(out)} --speed-only {args.speed_only}{rev_flag}"
    lines = ["# Speed of our codec", "", f"Command: `.venv/bin/python benchmarks/rd.py {cmd}`.",
             f"Package measured: {revision}.", ""]
    for name, sp in out.items():
        enc = ", ".join(f"{t:.2f}" for t in sp["encode_runs"])
        dec = ", ".join(f"{t:.2f}" for t in sp["decode_runs"])
        lines += [f"{speed_line(name, sp)}; runs: encode {enc} s, decode {dec} s", ""]
    (args.out / "rd_speed.md").write_text("\n".join(lines))
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sequences", nargs="+", default=["sample", "horse", "cow"], choices=list(SEQUENCES))
    ap.add_argument("--quick", action="store_true", help="a few settings per codec (a smoke run)")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    ap.add_argument("--skip-ours", action="store_true", help="baselines only")
    ap.add_argument("--codec-rev", metavar="REV",
                    help="benchmark the package as committed at REV (e.g. HEAD), not the working tree")
    ap.add_argument("--speed-only", type=int, metavar="RUNS", default=0,
                    help="only time our codec (RUNS encodes/decodes at the default quality) -> rd_speed.md")
    ap.add_argument("--famc", metavar="BUILD", default=os.environ.get("MESHLAB_MOTION_FAMC"),
                    help="folder of the built FAMC binaries (benchmarks/famc/build.sh; default "
                         "$MESHLAB_MOTION_FAMC): adds FAMC and ours/FAMC; skipped with a message without it")
    args = ap.parse_args(argv)
    famc_bins = famc_binaries_or_reason(args.famc)
    revision = (use_committed_package(args.codec_rev) if args.codec_rev
                else f"working tree; `meshlab_motion/codec` last committed at {codec_revision()}")
    grid = QUICK if args.quick else FULL
    args.out.mkdir(parents=True, exist_ok=True)

    def log(msg):
        print(msg, flush=True)

    if args.speed_only:
        return speed_report(args, revision, log)
    results = {}
    t_start = time.perf_counter()
    for name in args.sequences:
        path = sequence_path(name)
        if path is None:
            where = "samples/" if name == "sample" else SEQUENCES[name].resolve()
            log(f"{name}: skipped, no frames at {where}")
            continue
        res = benchmark_sequence(name, path, grid, args.quick, args.skip_ours, log, famc_bins)
        res["package"] = revision
        results[name] = res
        (args.out / f"rd_{name}.json").write_text(json.dumps(res, indent=1, default=float) + "\n")
        md = markdown_sequence(name, res["info"], res["points"], res["comparison"], res["target"],
                               res["draco_order_check"], res["speed"])
        (args.out / f"rd_{name}.md").write_text(md + f"\nPackage measured: {revision}.\n")
    if not results:
        log("no sequence found: nothing written")
        return 1
    plot(results, args.out / "rd.png")
    cmd = " ".join(sys.argv[1:] if argv is None else argv)
    summary = ["# Rate–distortion summary", "",
               f"Command: `.venv/bin/python benchmarks/rd.py {cmd}`"
               f" ({time.perf_counter() - t_start:.0f} s on "
               f"{platform.machine()}, {platform.python_version()}). Plot: `benchmarks/results/rd.png`.",
               f"Package measured: {revision}.", ""]
    for name, res in results.items():
        summary += [f"## {name}", "", comparison_table(res["comparison"]), ""]
        for t in res["target"] or []:
            summary += [absolute_line(name, t), ""]
        if res["speed"]:
            summary += [speed_line(name, res["speed"]), ""]
        table = breakdown_table(res)
        if table:
            summary += ["Where our bytes go (bpvf by section):", "", table, ""]
        if res["ours"] != "run":
            summary += [f"Our codec: {res['ours']}.", ""]
        if res["famc"] != "run":
            summary += [f"FAMC {res['famc']} (see benchmarks/README.md, \"FAMC\").", ""]
    (args.out / "rd_summary.md").write_text("\n".join(summary))
    log(f"wrote {args.out} in {time.perf_counter() - t_start:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
