"""What `--max-frame-kg` costs and why frames exceed `--target-kg` (docs/codec.md, "Per-frame bound").

```
.venv/bin/python benchmarks/frame_bound.py /work/lab/corpus/softbody-cube ../shared/data/cow --target-kg 0.5
.venv/bin/python benchmarks/frame_bound.py tests/data/blender-scenes/panel/panel.usdc --bounds none auto 0.75
.venv/bin/python benchmarks/frame_bound.py /work/lab/corpus/* samples/creature --target-kg 0.5 0.2 0.1
```

Every sequence is coded as `compress -o --target-kg T` codes it (`pipeline.run(file=True)`: the same bytes,
decoded again) once per bound (`none`, `auto` = 1.2 x T, or a number), and one line per bound gives the bytes,
the sequence KG, the worst frame (its KG and number) and how many frames are over 1.2 x T. For the first
bound, the frames over 1.2 x T are split by which of the three factors of their KG is largest,
``KG_f / T = (fragment KG / T) * sqrt(err_f / fragment's mean err) * sqrt(fragment's mean den / den_f)``:
the rate control's allocation between fragments, the error's concentration on a few frames of a fragment,
the frame's own spread. With several inputs, a last line per target and bound gives the totals (bytes and
their cost against the first bound, encode CPU seconds, worst frame). Errors over the input's vertices;
tuning and report sets are the caller's business (say which is which).
"""

from __future__ import annotations

import argparse
import time
import warnings

import numpy as np

from meshlab_motion import codec, metrics, pipeline
from meshlab_motion.sequence import restore_input_order


def bound_value(text: str):
    return None if text == "none" else text if text == "auto" else float(text)


def measure(anim, target: float, bound) -> dict:
    t = time.process_time()
    options = codec.EncodeOptions(target_kg=target, choose="auto", max_frame_kg=bound)
    res = pipeline.run(anim, None, options=options, file=True)
    cl = anim.cleaning
    A, B = restore_input_order(anim.frames, cl), restore_input_order(res.frames, cl)
    D, C = A - B, A - A.mean(axis=1, keepdims=True)
    num, den = np.einsum("fik,fik->f", D, D), np.einsum("fik,fik->f", C, C)
    per_frame = metrics.per_frame_kg(A, B)
    over = np.flatnonzero(per_frame > 1.2 * target)
    why = {"fragment": 0, "concentration": 0, "spread": 0}
    fragments = [f["frames"] for f in res.report["file"]["fragments"]]
    for i in over:
        a, b = next((a, b) for a, b in fragments if a <= i < b)
        terms = {"fragment": np.log(100 * np.sqrt(num[a:b].sum() / den[a:b].sum()) / target),
                 "concentration": 0.5 * np.log(num[i] / num[a:b].mean()),
                 "spread": 0.5 * np.log(den[a:b].mean() / den[i])}
        why[max(terms, key=terms.get)] += 1
    corrected = sum(len(f.get("corrected_frames", ())) for f in res.report["file"]["fragments"])
    return {"bytes": res.report["file"]["bytes"], "kg": res.report["kg_error"], "corrected": corrected,
            "worst": float(per_frame.max()), "frame": int(per_frame.argmax()) + 1, "over": int(over.size),
            "why": why, "cpu": time.process_time() - t}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("inputs", nargs="+", help="frame folders or animation files")
    ap.add_argument("--target-kg", type=float, nargs="+", default=[0.5], help="one or more targets")
    ap.add_argument("--bounds", nargs="+", default=["none", "auto"], help="none, auto or a number each")
    args = ap.parse_args(argv)
    warnings.simplefilter("ignore")  # the readers' notes
    totals: dict = {}
    for src in args.inputs:
        anim = pipeline.load(src)
        for target in args.target_kg:
            base = None
            for k, text in enumerate(args.bounds):
                r = measure(anim, target, bound_value(text))
                base = r["bytes"] if base is None else base
                t = totals.setdefault((target, text), {"bytes": 0, "cpu": 0.0, "worst": 0.0, "n": 0})
                t["bytes"] += r["bytes"]
                t["cpu"] += r["cpu"]
                t["worst"] = max(t["worst"], r["worst"])
                t["n"] += 1
                cost = f"{100 * (r['bytes'] / base - 1):+.1f} %"
                line = (f"{src} [{anim.n_frames} x {anim.n_vertices}] T {target:g} bound {text}: "
                        f"{r['bytes']} B ({cost}), KG {r['kg']:.3f} %, "
                        f"worst frame {r['worst']:.3f} % (frame {r['frame']}), "
                        f"{r['over']} frames over {1.2 * target:.3g} %, {r['corrected']} corrected, "
                        f"{r['cpu']:.1f} CPU s")
                if k == 0 and r["over"]:
                    line += "; largest factor: " + ", ".join(f"{n} {c}" for n, c in r["why"].items())
                print(line, flush=True)
    if len(args.inputs) > 1:
        for target in args.target_kg:
            first = totals[target, args.bounds[0]]
            for text in args.bounds:
                t = totals[target, text]
                print(f"all {t['n']} inputs, T {target:g} bound {text}: {t['bytes']} B "
                      f"({100 * (t['bytes'] / first['bytes'] - 1):+.1f} %), worst frame {t['worst']:.3f} %, "
                      f"{t['cpu']:.1f} CPU s ({t['cpu'] / first['cpu']:.2f} x)", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
