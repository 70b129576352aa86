"""Encoding and decoding throughput of meshlab-motion against Draco, in one run (issue 10, speed).

```
.venv/bin/python benchmarks/speed.py                          # horse, cow, a generated sequence
.venv/bin/python benchmarks/speed.py --sequences horse --repeats 1
.venv/bin/python benchmarks/speed.py --generated 300x30       # frames x make_sample --freq
```

For every sequence, each repetition runs, one after the other (so that both codecs see the same load
on a shared machine; the report gives medians and the ratios of medians):

* **ours, whole process**: ``meshlab-motion compress SEQ -o F.mmc --target-kg 0.2`` and
  ``meshlab-motion decompress F.mmc -o DIR`` as subprocesses (Python start, imports, reading and
  writing the OBJ files included), wall clock;
* **ours, in the library** (the sequence already in memory): ``encode_animation(anim,
  Params(**RECOMMENDED_PARAMS), target_kg=0.2)`` with its stages (analysis, bases, transform, side
  information, rate control, the check decode); ``decode_bytes`` cold (the bases rebuilt from faces
  and labels) and warm (the bases already built: what a player pays per file once it has them), the
  bases' build alone, and the decoder's stages (bit planes, inverse transform);
* **Draco per frame** (DracoPy, ``compression_level=10``): every frame encoded and decoded on its own
  with the quantization (bits) of smallest files whose KG error is at most ours (chosen once, before
  timing; ``baselines.draco_run``).

Throughput is in vertex-frames per second (frames x input vertices / seconds). Wall-clock and CPU
(``process_time``) seconds are both reported: on a loaded machine CPU time is the steadier one.
Results: ``benchmarks/results/speed.json`` and ``speed.md``.
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import json
import os
import platform
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(ROOT))

import baselines as bl  # noqa: E402

DATA = ROOT / ".." / "shared" / "data"
SEQUENCES = {"horse": DATA / "horse-gallop", "cow": DATA / "cow", "sample": ROOT / "samples" / "creature"}
TARGET_KG = 0.2


def kg_options():
    """The codec's options of every run here: the KG target, everything else by default."""
    from meshlab_motion.codec import EncodeOptions

    return EncodeOptions(target_kg=TARGET_KG)

#: The generated sequence benchmarked by default: not the one the kernels were profiled on
#: (``make_sample.py --frames 200 --freq 32 --seed 1``).
DEFAULT_GENERATED = "180x32"  # about the 175 x 10k sequence of issue 10
GENERATED_SEED = 11
#: Issue 19 #4: whole-process ``compress -o --target-kg 0.2`` at least 400,000 vf/s and at most twice
#: Draco's time; decoding at least 1.5 M vf/s with the bases built and at most twice Draco's time.
GOALS = {"encode_vfps": 400_000, "decode_vfps": 1_500_000, "ratio": 2.0}


class Timer:
    """Wall and CPU seconds of a block."""

    def __enter__(self):
        self.w, self.c = time.perf_counter(), time.process_time()
        return self

    def __exit__(self, *exc):
        self.wall = time.perf_counter() - self.w
        self.cpu = time.process_time() - self.c


class StageTimes:
    """Wrap module functions so that their CPU time (all threads) is summed by name while active."""

    def __init__(self, targets: dict):
        self.targets = targets  # name -> (module, attribute)
        self.seconds = dict.fromkeys(targets, 0.0)

    def __enter__(self):
        self.saved = {}
        for name, (mod, attr) in self.targets.items():
            fn = getattr(mod, attr)
            self.saved[name] = fn

            def wrapped(*a, _fn=fn, _name=name, **k):
                t = time.process_time()
                try:
                    return _fn(*a, **k)
                finally:
                    self.seconds[_name] += time.process_time() - t

            setattr(mod, attr, wrapped)
        return self

    def __exit__(self, *exc):
        for name, (mod, attr) in self.targets.items():
            setattr(mod, attr, self.saved[name])


def generated_sequence(spec: str, where: Path) -> Path:
    """``FRAMESxFREQ`` -> a folder made by samples/make_sample.py (kept in ``where``)."""
    frames, freq = (int(x) for x in spec.lower().split("x"))
    out = where / f"generated-{frames}x{freq}-seed{GENERATED_SEED}"
    if not (out.is_dir() and len(list(out.glob("*.obj"))) == frames):
        shutil.rmtree(out, ignore_errors=True)
        subprocess.run(
            [sys.executable, str(ROOT / "samples" / "make_sample.py"), "--out", str(out), "--frames",
             str(frames), "--freq", str(freq), "--seed", str(GENERATED_SEED)],
            check=True, capture_output=True,
        )
    return out


def cli(args: list[str]) -> dict:
    """Wall and CPU (user + system) seconds of one ``python -m meshlab_motion ARGS`` process."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    subprocess.run([sys.executable, "-m", "meshlab_motion", *args], check=True, capture_output=True, env=env)
    wall = time.perf_counter() - t
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    return {"wall": wall, "cpu": (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)}


def draco_timed(original: np.ndarray, faces: np.ndarray, bits: int) -> dict:
    """Draco per frame (level 10, normal encoding): wall and CPU seconds of encoding and decoding all
    frames, and the bytes."""
    import DracoPy

    faces32 = np.ascontiguousarray(faces, dtype=np.uint32)
    with Timer() as te:
        blobs = [DracoPy.encode(x, faces32, quantization_bits=bits, compression_level=10,
                                preserve_order=False) for x in original]
    with Timer() as td:
        for b in blobs:
            DracoPy.decode(b).points  # noqa: B018 -- decoding is what is timed
    return {"encode_wall": te.wall, "encode_cpu": te.cpu, "decode_wall": td.wall, "decode_cpu": td.cpu,
            "bytes": sum(len(b) for b in blobs)}


def draco_bits_for(original: np.ndarray, faces: np.ndarray, kg_max: float) -> tuple[int, float]:
    """Smallest Draco quantization (bits) whose KG error is at most ``kg_max`` (8..20 bits)."""
    from meshlab_motion.metrics import kg_error

    sub = original[:: max(1, original.shape[0] // 12)]  # the error is per frame: a subset decides
    for q in range(8, 21):
        if kg_error(sub, bl.draco_run(sub, faces, q).decoded) <= kg_max:
            return q, kg_error(original, bl.draco_run(original, faces, q).decoded)
    raise RuntimeError(f"Draco does not reach KG {kg_max} % with 20 bits")


def ours_library(anim) -> dict:
    """One in-library encode and decode of ours, with stages."""
    from meshlab_motion.codec import RECOMMENDED_PARAMS, CodecCache, bitplane, decode, encode, shared
    from meshlab_motion.method import Params

    params = Params(**RECOMMENDED_PARAMS)
    with Timer() as te:  # every call builds its bases unless given a cache: this one is cold
        data, rep = encode.encode_animation(anim, params, kg_options(), return_report=True)
    sec = rep["seconds"]
    fixed = sum(sec.get(k, 0.0) for k in ("analysis", "bases", "transform", "side_info"))
    enc = {
        "wall": te.wall,
        "cpu": te.cpu,
        "stages": {
            "analysis": sec.get("analysis", 0.0),
            "bases": sec.get("bases", 0.0),
            "transform": sec.get("transform", 0.0),
            "side_info": sec.get("side_info", 0.0),
            "rate_control_and_coding": rep["seconds_encode"] - fixed,
            "check_decode": te.wall - rep["seconds_encode"],
        },
        "bytes": len(data),
        "bpvf": rep["bpvf"],
        "kg": rep["kg"],
    }
    stages = {"bases": (shared, "segmentation_bases"), "bit_planes": (bitplane, "decode_planes"),
              "inverse_transform": (decode, "inverse_spatial")}
    cache = CodecCache()  # what a player keeps between calls
    with StageTimes(stages) as st, Timer() as tc:
        decode.decode_bytes(data, cache=cache)
    with StageTimes(stages) as sw, Timer() as tw:
        dec = decode.decode_bytes(data, cache=cache)
    with Timer() as tb:
        for labels in dec.analysis.segment_labels:
            shared.segmentation_bases(dec.animation.faces, labels)
    return {
        "encode": enc,
        "decode_cold": {"wall": tc.wall, "cpu": tc.cpu, "stages": st.seconds},
        "decode_warm": {"wall": tw.wall, "cpu": tw.cpu, "stages": sw.seconds},
        "bases_build": {"wall": tb.wall, "cpu": tb.cpu},
        "data": data,
    }


def bench_sequence(name: str, path: Path, repeats: int, tmp: Path, proposal: bool = False) -> dict:
    with Timer() as tl:
        anim, original, faces = load_reference(path)
    F, N0 = original.shape[:2]
    vf = F * N0
    print(f"{name}: {F} frames x {N0} vertices ({vf:,} vertex-frames), loaded in {tl.wall:.1f} s", flush=True)
    runs = []
    qbits = None
    for rep in range(repeats):
        lib = ours_library(anim)
        ours_kg = lib["encode"]["kg"]
        if qbits is None:
            qbits, draco_kg = draco_bits_for(original, faces, ours_kg)
        mmc = tmp / f"{name}.mmc"
        out = tmp / f"{name}-out"
        shutil.rmtree(out, ignore_errors=True)
        enc_proc = cli(["compress", str(path), "-o", str(mmc), "--target-kg", str(TARGET_KG), "--overwrite",
                        "--quiet"])
        dec_proc = cli(["decompress", str(mmc), "-o", str(out), "--overwrite"])
        shutil.rmtree(out, ignore_errors=True)
        same = mmc.read_bytes() == lib["data"]
        draco = draco_timed(original, faces, qbits)
        draco.update(bpvf=8.0 * draco["bytes"] / vf, kg=draco_kg, bits=qbits)
        lib.pop("data")
        runs.append({"ours": lib, "ours_process": {"compress": enc_proc, "decompress": dec_proc,
                                                    "same_file_as_library": same}, "draco": draco})
        print(f"  run {rep + 1} (cpu s): ours encode {lib['encode']['cpu']:.2f}, decode warm "
              f"{lib['decode_warm']['cpu']:.3f}, cold {lib['decode_cold']['cpu']:.3f}, compress process "
              f"{enc_proc['cpu']:.2f}, decompress process {dec_proc['cpu']:.2f}; Draco ({qbits} bits) encode "
              f"{draco['encode_cpu']:.2f}, decode {draco['decode_cpu']:.3f}", flush=True)
    summary = {"frames": F, "vertices": N0, "vertex_frames": vf, "load_s": tl.wall, "repeats": repeats,
               "draco_quantization_bits": qbits}
    first = runs[0]["ours"]["encode"]
    summary["ours_file"] = {"bytes": first["bytes"], "bpvf": first["bpvf"], "kg": first["kg"],
                            "same_file_process_and_library": all(
                                r["ours_process"]["same_file_as_library"] for r in runs)}
    summary["draco_file"] = {k: runs[0]["draco"][k] for k in ("bytes", "bpvf", "kg")}
    for kind in ("cpu", "wall"):
        def m(f):
            return statistics.median(f(r) for r in runs)

        t = {
            "ours_compress_process": m(lambda r, kind=kind: r["ours_process"]["compress"][kind]),
            "ours_decompress_process": m(lambda r, kind=kind: r["ours_process"]["decompress"][kind]),
            "ours_encode_library": m(lambda r, kind=kind: r["ours"]["encode"][kind]),
            "ours_decode_warm": m(lambda r, kind=kind: r["ours"]["decode_warm"][kind]),
            "ours_decode_cold": m(lambda r, kind=kind: r["ours"]["decode_cold"][kind]),
            "ours_bases_build": m(lambda r, kind=kind: r["ours"]["bases_build"][kind]),
            "draco_encode": m(lambda r, kind=kind: r["draco"][f"encode_{kind}"]),
            "draco_decode": m(lambda r, kind=kind: r["draco"][f"decode_{kind}"]),
        }
        summary[kind] = {
            "seconds": t,
            "vfps": {k: vf / v for k, v in t.items() if k != "ours_bases_build"},
            "ratios_ours_over_draco": {
                "encode_process": t["ours_compress_process"] / t["draco_encode"],
                "encode_library": t["ours_encode_library"] / t["draco_encode"],
                "decode_warm": t["ours_decode_warm"] / t["draco_decode"],
                "decode_cold": t["ours_decode_cold"] / t["draco_decode"],
            },
        }
    summary["ours_encode_stages_wall_s"] = {
        k: statistics.median(r["ours"]["encode"]["stages"][k] for r in runs) for k in first["stages"]}
    summary["ours_decode_warm_stages_cpu_s"] = {
        k: statistics.median(r["ours"]["decode_warm"]["stages"][k] for r in runs)
        for k in runs[0]["ours"]["decode_warm"]["stages"]}
    summary["bytes_ours_over_draco"] = first["bytes"] / runs[0]["draco"]["bytes"]
    summary["runs"] = runs
    if proposal:
        summary["proposal_estimated_klt_search"] = proposal_estimates(anim)
    return summary


@contextlib.contextmanager
def exact_klt_search():
    """The KLT column and leakage choices on exactly coded sizes (``FragmentCoder.size``: every candidate
    entropy-coded), as the codec chose them before it compared estimated sizes
    (``FragmentCoder.estimated_size``, ``bitplane.estimate_planes``). Files may differ when two
    candidates are within the estimate's error (~0.02 %) of each other."""
    from meshlab_motion.codec.fragment_coder import FragmentCoder

    real = FragmentCoder.estimated_size
    FragmentCoder.estimated_size = FragmentCoder.size
    try:
        yield
    finally:
        FragmentCoder.estimated_size = real


def proposal_estimates(anim) -> dict:
    """The codec's KLT column search (estimated sizes) against the exactly coded one (CPU seconds)."""
    from meshlab_motion.codec import RECOMMENDED_PARAMS, encode
    from meshlab_motion.method import Params

    params = Params(**RECOMMENDED_PARAMS)
    out = {}
    for mode in ("exact", "estimated"):
        with contextlib.ExitStack() as stack:  # cold: nothing is kept between calls
            if mode == "exact":
                stack.enter_context(exact_klt_search())
            with Timer() as t:
                data, rep = encode.encode_animation(anim, params, kg_options(), return_report=True)
        rs = rep["rate_search"]
        out[mode] = {"cpu": t.cpu, "wall": t.wall, "bytes": len(data), "kg": rep["kg"],
                     "klt_columns": rs["klt_columns"]["chosen"], "klt_leakage": rs["klt_leakage"]["chosen"],
                     "md5": hashlib.md5(data).hexdigest()}
    out["same_file"] = out["exact"]["md5"] == out["estimated"]["md5"]
    return out


def load_reference(path: Path):
    """The cleaned Animation, the input positions ``(F, N0, 3)`` and the input faces ``(M0, 3)``."""
    from meshlab_motion.exchange import load_sequence
    from meshlab_motion.sequence import restore_input_order

    anim = load_sequence(path)
    return anim, restore_input_order(anim.frames, anim.cleaning), np.asarray(
        anim.cleaning.original_faces, dtype=np.int64
    )


def markdown(results: dict, meta: dict) -> str:
    lines = [
        "# Speed: meshlab-motion against Draco (issues 10 #4, 19 #4)",
        "",
        f"`{meta['command']}` — {meta['when']}, {meta['machine']}; load average at start "
        f"{meta['load_start']}, at end {meta['load_end']}. Other jobs share the 2 cores: wall-clock "
        "figures are inflated by the load, so CPU seconds (user + system, all threads) come first; the "
        "ratios are of medians measured in the same run, one codec right after the other.",
        "",
        f"Ours: `compress -o --target-kg {TARGET_KG}` (recommended parameters, KLT in time, rate control "
        "included). Draco: DracoPy per frame, level 10, the quantization of smallest files whose KG is at "
        "most ours. vf/s = vertex-frames per second (frames x input vertices / seconds). Library = the "
        "sequence already in memory; process = the whole `python -m meshlab_motion` command (start, "
        "imports, OBJ reading/writing, the check decode `compress` does). Warm decode = the file's bases "
        "already built (what a player pays per decode); cold = rebuilt from faces and labels.",
        "",
        "| sequence | F x N | ours bpvf / KG % | Draco bits: bpvf / KG % |",
        "|---|---|---|---|",
    ]
    for name, r in results.items():
        o, d = r["ours_file"], r["draco_file"]
        lines.append(f"| {name} | {r['frames']} x {r['vertices']} | {o['bpvf']:.3f} / {o['kg']:.4f} | "
                     f"{r['draco_quantization_bits']}: {d['bpvf']:.3f} / {d['kg']:.4f} |")
    for kind in ("cpu", "wall"):
        lines += [
            "",
            f"**{kind.upper()} seconds** (vf/s in brackets; ratio = ours / Draco, > 1 means slower)",
            "",
            "| sequence | compress process | encode library | Draco encode | ratio process, library "
            "| decode warm | bases build | decode cold | decompress process | Draco decode "
            "| ratio warm, cold |",
            "|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        for name, r in results.items():
            t, v, q = r[kind]["seconds"], r[kind]["vfps"], r[kind]["ratios_ours_over_draco"]

            def c(k, t=t, v=v):
                return f"{t[k]:.3f} ({v[k]:,.0f})"

            lines.append(
                f"| {name} | {c('ours_compress_process')} | {c('ours_encode_library')} | "
                f"{c('draco_encode')} | "
                f"{q['encode_process']:.1f}, {q['encode_library']:.1f} | {c('ours_decode_warm')} | "
                f"{t['ours_bases_build']:.3f} | {c('ours_decode_cold')} | {c('ours_decompress_process')} | "
                f"{c('draco_decode')} | {q['decode_warm']:.2f}, {q['decode_cold']:.2f} |"
            )
    first = next(iter(results.values()))
    es, ds = first["ours_encode_stages_wall_s"], first["ours_decode_warm_stages_cpu_s"]
    lines += ["", "Stages of our library encode (wall s, from the encoder's report) and of the warm decode "
              "(CPU s), medians:", "",
              "| sequence | " + " | ".join(es) + " | decode: " + " | ".join(ds) + " |",
              "|---|" + "---|" * (len(es) + len(ds))]
    for name, r in results.items():
        e, d = r["ours_encode_stages_wall_s"], r["ours_decode_warm_stages_cpu_s"]
        lines.append(f"| {name} | " + " | ".join(f"{x:.3f}" for x in e.values()) + " | " +
                     " | ".join(f"{x:.3f}" for x in d.values()) + " |")
    lines += ["", f"Goals (issue 19 #4): encoding >= {GOALS['encode_vfps']:,} vf/s whole process and <= "
              f"{GOALS['ratio']:g}x Draco's time, decoding >= {GOALS['decode_vfps']:,} vf/s once the bases "
              f"are built and <= {GOALS['ratio']:g}x Draco's time (CPU seconds; the decompress process "
              "writes OBJ files, Draco's decode does not).", ""]

    def met(ok):
        return "met" if ok else "NOT met"

    for name, r in results.items():
        ec, dc, q = r["cpu"]["vfps"], r["wall"]["vfps"], r["cpu"]["ratios_ours_over_draco"]
        lines.append(
            f"* {name}: encode {ec['ours_compress_process']:,.0f} vf/s per CPU second whole process "
            f"({dc['ours_compress_process']:,.0f} wall), {ec['ours_encode_library']:,.0f} in the library "
            f"-> {met(ec['ours_compress_process'] >= GOALS['encode_vfps'])}; {q['encode_process']:.1f}x "
            f"Draco's time -> {met(q['encode_process'] <= GOALS['ratio'])}; decode warm "
            f"{ec['ours_decode_warm']:,.0f} vf/s per CPU second ({dc['ours_decode_warm']:,.0f} wall) -> "
            f"{met(ec['ours_decode_warm'] >= GOALS['decode_vfps'])}; {q['decode_warm']:.2f}x Draco's time "
            f"-> {met(q['decode_warm'] <= GOALS['ratio'])}; same file from the process and the library: "
            f"{r['ours_file']['same_file_process_and_library']}"
        )
    if any("proposal_estimated_klt_search" in r for r in results.values()):
        lines += ["", "The KLT column search on exactly coded sizes (`exact_klt_search`, what the codec did "
                  "before) against the codec's, on estimated sizes; library encode, CPU s:", "",
                  "| sequence | exact: CPU s, bytes, k1, leakage | estimated: CPU s, bytes, k1, leakage | "
                  "same file |", "|---|---|---|---|"]
        for name, r in results.items():
            pr = r.get("proposal_estimated_klt_search")
            if pr:
                a, b = pr["exact"], pr["estimated"]
                lines.append(f"| {name} | {a['cpu']:.2f}, {a['bytes']}, {a['klt_columns']}, "
                             f"{a['klt_leakage']} | {b['cpu']:.2f}, {b['bytes']}, {b['klt_columns']}, "
                             f"{b['klt_leakage']} | {pr['same_file']} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sequences", nargs="+", default=["horse", "cow", "generated"],  # "sample": smoke test
                    choices=[*SEQUENCES, "generated"])
    ap.add_argument("--generated", default=DEFAULT_GENERATED, metavar="FRAMESxFREQ")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    ap.add_argument("--work", type=Path, default=None, help="folder for generated sequences and files")
    ap.add_argument("--proposal", action="store_true",
                    help="also time the KLT search on exactly coded sizes against the codec's estimated one")
    args = ap.parse_args(argv)
    work = args.work or Path(tempfile.mkdtemp(prefix="mm-speed-"))
    work.mkdir(parents=True, exist_ok=True)
    meta = {
        "command": "benchmarks/speed.py " + " ".join(argv if argv is not None else sys.argv[1:]),
        "when": time.strftime("%Y-%m-%d %H:%M"),
        "machine": f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}",
        "load_start": " ".join(f"{x:.2f}" for x in os.getloadavg()),
    }
    results = {}
    for name in args.sequences:
        if name == "generated":
            path = generated_sequence(args.generated, work)
            key = path.name
        else:
            path = SEQUENCES[name].resolve()
            key = name
            if not path.is_dir():
                print(f"{name}: {path} not present, skipped")
                continue
        results[key] = bench_sequence(key, path, args.repeats, work, args.proposal)
    meta["load_end"] = " ".join(f"{x:.2f}" for x in os.getloadavg())
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "speed.json").write_text(json.dumps({"meta": meta, "results": results}, indent=1))
    (args.out / "speed.md").write_text(markdown(results, meta))
    print(markdown(results, meta))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
