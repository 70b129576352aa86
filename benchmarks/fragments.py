"""What temporal fragments cost: one block against fragments of at most L frames, motion-chosen
boundaries against equal-length ones of the same count, shared shapes on and off.

Every file is coded with the codec's own closed-loop rate control at the same KG target (default 0.2 %,
over the input's vertices) and ``Params(clusters=1, segments=1, max_segment_vertices=1000)``; the
whole file is counted. Two sets of sequences:

* ``tuning``: generated sequences (seed 11) the defaults (``DEFAULT_FRAGMENT_FRAMES``,
  ``DEFAULT_BOUNDARIES``, ``DEFAULT_SHAPES``) were chosen on -- with L = 32, 64, 128 and shapes on/off;
* ``report``: cow (../shared/data, 204 frames) and generated sequences with another seed (7, the
  one of ``samples/make_sample.py``) and other lengths and motions, never used for tuning.

Generated sequences are the sample creature of ``samples/make_sample.py`` (a geodesic-sphere animal,
``10 freq^2 + 2`` vertices): ``slow`` is ``make_sample.py --frames F --cycles 2`` (two gait cycles over
the clip, whatever its length), ``trot`` has one gait cycle every 40 frames, ``varying`` changes gait speed
five times (runs of whole cycles with periods 30, 80, 45, 120 and 25 frames), so its motion has places
where it changes -- where motion-chosen boundaries could help.

    .venv/bin/python benchmarks/fragments.py                 # report set -> results/fragments.{json,md}
    .venv/bin/python benchmarks/fragments.py --set tuning    # -> results/fragments_tuning.{json,md}
    .venv/bin/python benchmarks/fragments.py --sequences cow --kg 0.5

Timings are wall clock on the shared 2-core machine (noisy; compare within one run).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "samples"))

import make_sample  # noqa: E402

from meshlab_motion import Animation  # noqa: E402
from meshlab_motion.codec import EncodeOptions, decode_bytes, encode_animation  # noqa: E402
from meshlab_motion.codec.encode import input_kg  # noqa: E402
from meshlab_motion.method import Params  # noqa: E402

DATA = ROOT / ".." / "shared" / "data"
RESULTS = ROOT / "benchmarks" / "results"
PARAMS = Params(clusters=1, segments=1, max_segment_vertices=1000)
VARYING = [(30, 3), (80, 2), (45, 4), (120, 1), (25, 2)]  # (period, cycles) of the "varying" runs


def creature(kind: str, n_frames: int, seed: int, freq: int = 17) -> Animation:
    """A generated sequence (see the module docstring)."""
    sphere, faces = make_sample.geodesic_sphere(freq)
    rest, limbs = make_sample.rest_shape(sphere, seed)
    if kind == "slow":
        X = make_sample.animate(rest, limbs, n_frames)
    elif kind == "trot":
        X = make_sample.animate(rest, limbs, n_frames, cycles=n_frames / 40.0)
    elif kind == "varying":  # whole cycles per run, so runs join without a jump; repeated to length
        runs, total, i = [], 0, 0
        while total < n_frames:
            period, cycles = VARYING[i % len(VARYING)]
            n = period * cycles
            runs.append(make_sample.animate(rest, limbs, n, cycles=cycles))
            total += n
            i += 1
        X = np.concatenate(runs)[:n_frames]
    else:
        raise ValueError(kind)
    return Animation(X, faces, tuple(f"{k + 1:04d}.obj" for k in range(n_frames)))


SETS = {
    "tuning": [("slow", 400, 11), ("trot", 512, 11), ("varying", 600, 11)],
    "report": [("cow", 204, 0), ("slow", 600, 7), ("trot", 400, 7), ("varying", 800, 7)],
}
CONFIGS = {
    "tuning": [
        ("one block", dict(fragment_frames=10**6)),
        ("L=64 equal", dict(fragment_frames=64, boundaries="fixed")),
        ("L=64 motion", dict(fragment_frames=64, boundaries="motion")),
        ("L=64 motion, no shapes", dict(fragment_frames=64, boundaries="motion", shapes=0)),
        ("L=32 motion", dict(fragment_frames=32, boundaries="motion")),
        ("L=128 motion", dict(fragment_frames=128, boundaries="motion")),
    ],
    "report": [
        ("one block", dict(fragment_frames=10**6)),
        ("L=64 equal", dict(fragment_frames=64, boundaries="fixed")),
        ("L=64 motion", dict(fragment_frames=64, boundaries="motion")),
        ("L=64 motion, no shapes", dict(fragment_frames=64, boundaries="motion", shapes=0)),
    ],
}


def load(name: str, n_frames: int, seed: int) -> tuple[str, Animation]:
    if name == "cow":
        from meshlab_motion.exchange import load_sequence

        path = DATA / "cow"
        if not path.exists():
            raise FileNotFoundError(f"{path} is missing")
        return "cow", load_sequence(path)
    return f"{name}-{n_frames} (seed {seed})", creature(name, n_frames, seed)


def run(set_name: str, kg: float, only: list[str] | None, log) -> list[dict]:
    rows = []
    for name, F, seed in SETS[set_name]:
        if only and name not in only:
            continue
        try:
            label, anim = load(name, F, seed)
        except FileNotFoundError as exc:
            log(f"skip {name}: {exc}")
            continue
        log(f"{label}: {anim.n_frames} frames x {anim.n_vertices} vertices")
        base = None
        for cname, kw in CONFIGS[set_name]:
            t = time.perf_counter()
            data, rep = encode_animation(anim, PARAMS, EncodeOptions(target_kg=kg, **kw), return_report=True)
            enc = time.perf_counter() - t
            t = time.perf_counter()
            dec = decode_bytes(data)
            dec_s = time.perf_counter() - t
            got = input_kg(anim, dec.animation.frames)
            row = {
                "sequence": label,
                "frames": anim.n_frames,
                "vertices": anim.n_vertices,
                "config": cname,
                "options": {k: v for k, v in kw.items() if k != "fragment_frames" or v < 10**6},
                "bytes": len(data),
                "bpvf": rep["bpvf"],
                "kg": got,
                "fragments": rep["n_fragments"],
                "fragment_starts": [f["frames"][0] for f in rep["fragments"]],
                "shapes": rep["shapes"],
                "bytes_by_section": rep["bytes_by_section"],
                "encode_s": enc,
                "decode_s": dec_s,
            }
            if base is None:
                base = row
            row["overhead"] = row["bytes"] / base["bytes"] - 1.0
            rows.append(row)
            log(
                f"  {cname:<24} {len(data):>9} B  {rep['bpvf']:7.4f} bpvf  {100 * row['overhead']:+6.1f} %  "
                f"KG {got:.4f}  {rep['n_fragments']:>3} fragments  shapes {rep['shapes']:>2}  "
                f"enc {enc:6.1f} s  dec {dec_s:5.2f} s"
            )
    return rows


def markdown(rows: list[dict], set_name: str, kg: float) -> str:
    out = [
        f"# Fragments against one block ({set_name} set, target KG {kg} %)",
        "",
        "`python benchmarks/fragments.py"
        + ("" if set_name == "report" else f" --set {set_name}")
        + (f" --kg {kg}" if kg != 0.2 else "")
        + "`; every file is the whole `.mmc` at the codec's closed-loop KG target; overhead against "
        "the one-block file of the same sequence. Times: wall clock, 2 shared cores (noisy).",
        "",
        "| sequence | config | fragments | shapes | bytes | bpvf | overhead | KG % | encode s | decode s |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        out.append(
            f"| {r['sequence']} | {r['config']} | {r['fragments']} | {r['shapes']} | {r['bytes']:,} | "
            f"{r['bpvf']:.4f} | {100 * r['overhead']:+.1f} % | {r['kg']:.4f} | {r['encode_s']:.1f} | "
            f"{r['decode_s']:.2f} |"
        )
    out += ["", "## Motion-chosen against equal-length boundaries (same fragment count)", ""]
    out += [
        "| sequence | L | equal bytes | motion bytes | motion vs equal | motion boundaries |",
        "|---|---|---:|---:|---:|---|",
    ]
    by = {}
    for r in rows:
        by.setdefault(r["sequence"], {})[r["config"]] = r
    wins = []
    for seq, cs in by.items():
        eq, mo = cs.get("L=64 equal"), cs.get("L=64 motion")
        if eq and mo:
            d = mo["bytes"] / eq["bytes"] - 1.0
            wins.append(d)
            out.append(
                f"| {seq} | 64 | {eq['bytes']:,} | {mo['bytes']:,} | {100 * d:+.2f} % | "
                f"{', '.join(map(str, mo['fragment_starts']))} |"
            )
    if wins:
        n_win = sum(d < 0 for d in wins)
        out += [
            "",
            f"Motion-chosen boundaries are smaller on {n_win} of {len(wins)} sequences "
            f"(mean {100 * float(np.mean(wins)):+.2f} %).",
        ]
    return "\n".join(out) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--set", choices=sorted(SETS), default="report")
    ap.add_argument("--kg", type=float, default=0.2)
    ap.add_argument("--sequences", nargs="*", default=None, help="cow slow trot varying")
    ap.add_argument("--out", type=Path, default=RESULTS)
    args = ap.parse_args(argv)

    def log(msg):
        print(msg, flush=True)

    rows = run(args.set, args.kg, args.sequences, log)
    stem = "fragments" if args.set == "report" else f"fragments_{args.set}"
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / f"{stem}.json").write_text(
        json.dumps({"kg": args.kg, "set": args.set, "rows": rows}, indent=1)
    )
    (args.out / f"{stem}.md").write_text(markdown(rows, args.set, args.kg))
    log(f"wrote {args.out / stem}.json and .md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
