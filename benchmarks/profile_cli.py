"""Profile one ``meshlab-motion`` command with a CPU-time clock (docs/profile.md).

```
.venv/bin/python benchmarks/profile_cli.py OUT.prof -- compress ../shared/data/cow -o /tmp/c.mmc \\
    --target-kg 0.2 --overwrite --quiet
.venv/bin/python benchmarks/profile_cli.py OUT.prof -- decompress /tmp/c.mmc -o /tmp/c-out
.venv/bin/python benchmarks/profile_cli.py --show BEFORE.prof AFTER.prof      # stage table + top entries
```

cProfile is driven by ``time.process_time`` (CPU seconds of the whole process, every thread), so the
figures do not depend on how many other jobs share the machine; ``python -m cProfile`` would measure
wall-clock time, which on a shared 2-core machine mostly measures the other jobs.
"""

from __future__ import annotations

import cProfile
import pstats
import re
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

#: (label, file suffix, function) of the stages reported; inclusive CPU seconds summed over calls.
STAGES = [
    ("parser + imports", "cli/__init__.py", "build_parser"),
    ("load frames (exchange.load_sequence)", "exchange/load.py", "load_sequence"),
    ("  OBJ parsing (read_obj_frame)", "exchange/obj.py", "read_obj_frame"),
    ("analysis (method.analyse)", "meshlab_motion/method.py", "analyse"),
    ("encode_animation", "codec/encode.py", "encode_animation"),
    ("  bases (eigh of the segment Laplacians)", "meshlab_motion/gft.py", "build_bases"),
    ("  shapes choice (choose_shapes)", "codec/shapes.py", "choose_shapes"),
    ("    shapes-only KG of the samples (samples_kg)", "codec/shapes.py", "samples_kg"),
    ("  global rate pass (curve_job)", "codec/fragment_coder.py", "curve_job"),
    ("  fragment jobs (encode_job)", "codec/fragment_coder.py", "encode_job"),
    ("  fragment transforms (FragmentCoder.__init__)", "codec/fragment_coder.py", "__init__"),
    ("  byte-budget searches (boundary_quality)", "codec/rate.py", "boundary_quality"),
    ("  KG step searches (lowest_quality)", "codec/rate.py", "lowest_quality"),
    ("  KLT choices (choose_klt)", "codec/fragment_coder.py", "choose_klt"),
    ("  quantization, all calls (FragmentCoder.quantize)", "codec/fragment_coder.py", "quantize"),
    ("  bit-plane coding, all calls (encode_planes)", "codec/bitplane.py", "encode_planes"),
    ("  fragment decodes: the encoder's checks (decode_fragment)", "codec/decode.py", "decode_fragment"),
    ("decode_bytes, all calls", "codec/decode.py", "decode_bytes"),
    ("decode_file, all calls", "codec/decode.py", "decode_file"),
    ("  shared shapes section (read_shapes)", "codec/decode.py", "read_shapes"),
    ("  the mesh's bases (labelling_bases)", "meshlab_motion/gft.py", "labelling_bases"),
    ("    read from the disk store (BasisStore.get)", "meshlab_motion/basis_store.py", "get"),
    ("  fragments (decode_fragment)", "codec/decode.py", "decode_fragment"),
    ("  bit-plane decoding (decode_planes)", "codec/bitplane.py", "decode_planes"),
    ("  inverse GFT (inverse_spatial)", "codec/transform.py", "inverse_spatial"),
    ("input-order copies (restore_input_order)", "meshlab_motion/sequence.py", "restore_input_order"),
    ("error report (metrics.error_report)", "meshlab_motion/metrics.py", "error_report"),
    ("OBJ frames written (frame_bytes)", "exchange/obj.py", "frame_bytes"),
]


def run(out: str, args: list[str]) -> int:
    from meshlab_motion.cli import main

    t0, c0 = time.perf_counter(), time.process_time()
    prof = cProfile.Profile(time.process_time)
    prof.enable()
    try:
        rc = main(args)
    except SystemExit as exc:  # argparse
        rc = exc.code
    prof.disable()
    prof.dump_stats(out)
    print(f"{' '.join(args)}: wall {time.perf_counter() - t0:.2f} s, CPU {time.process_time() - c0:.2f} s, "
          f"exit {rc}; profile in {out}", file=sys.stderr)
    return int(rc or 0)


def _inclusive(stats: pstats.Stats, suffix: str, name: str) -> float:
    return max((ct for (fn, _, fname), (_, _, _, ct, _) in stats.stats.items()
                if fn.endswith(suffix) and fname == name), default=0.0)


def _label(fn: str, line: int, name: str) -> str:
    fn = re.sub(r".*/(meshlab_motion/)", r"\1", fn)
    fn = re.sub(r".*/(site-packages|python3\.\d+)/", "", fn)
    return name if fn == "~" else f"{fn}:{line}({name})"


def show(paths: list[str], n_top: int = 12) -> None:
    stats = [pstats.Stats(p) for p in paths]
    names = [Path(p).stem for p in paths]
    print("| stage (CPU s) | " + " | ".join(names) + " |")
    print("|---|" + "---:|" * len(names))
    print("| whole command | " + " | ".join(f"{s.total_tt:.2f}" for s in stats) + " |")
    for label, suffix, name in STAGES:
        vals = [_inclusive(s, suffix, name) for s in stats]
        if any(vals):
            print(f"| {label} | " + " | ".join(f"{v:.2f}" if v else "—" for v in vals) + " |")
    for name, s in zip(names, stats, strict=True):
        print(f"\n{name}: top {n_top} by own CPU time (total {s.total_tt:.2f} s)\n")
        print("| calls | own s | incl. s | function |\n|---:|---:|---:|---|")
        rows = sorted(s.stats.items(), key=lambda kv: -kv[1][2])[:n_top]
        for (fn, line, fname), (_, nc, tt, ct, _) in rows:
            print(f"| {nc} | {tt:.2f} | {ct:.2f} | `{_label(fn, line, fname)}` |")


if __name__ == "__main__":
    if len(sys.argv) >= 2 and sys.argv[1] == "--show":
        show(sys.argv[2:])
    elif len(sys.argv) >= 3 and sys.argv[2] == "--":
        raise SystemExit(run(sys.argv[1], sys.argv[3:]))
    else:
        print(__doc__)
        raise SystemExit(2)
