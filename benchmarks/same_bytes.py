"""Check that the working tree writes the same ``.mmc`` bytes (and decodes the same frames) as a
committed revision, on real, sample, generated and fixture sequences at every rate mode (issue 10:
speed-ups must not change the files; issue 16: the codec's house rebuilt without a byte changing).

```
.venv/bin/python benchmarks/same_bytes.py --rev main                    # every sequence below
.venv/bin/python benchmarks/same_bytes.py --rev main --sequences horse wave
.venv/bin/python benchmarks/same_bytes.py --rev main --quick            # the small sequences only
.venv/bin/python benchmarks/same_bytes.py --rev main --data /work/shared/data   # real data elsewhere
```

Sequences: ``horse`` and ``cow`` (``../shared/data``), the bundled sample ``creature``, a generated
one (``samples/make_sample.py``, 60 frames), the test fixtures (``tests/data/blender-*``: OBJ frame
folders, USD, glTF, point caches) and the golden-file animations (``wave``, ``quads``:
``tests/golden/make_golden.py``). Every sequence is coded with every entry of ``SETTINGS`` by
``codec.encode_animation`` (rate control by step, quality, target KG, target bpvf; KLT/DCT; the
method's default parameters; fragments of 16 frames with motion boundaries, per-fragment rate scope,
no shapes, 2 worker processes, exact attributes); folders are also compressed by ``pipeline.compress``
(the streaming front end). A setting refused by the codec (a bpvf target the side information
exceeds) must be refused with the same message on both sides.

The revision's package is taken from a clean ``git archive`` into a temporary folder; each side
encodes in its own subprocess and builds the options with its own API (``codec.EncodeOptions`` where
it exists, keywords before). Exit status 0 when every file and every decoded array is identical.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / ".." / "shared" / "data"
FIXTURES = ROOT / "tests" / "data"

#: (tag, encode keywords; "params": "default" for Params(), else RECOMMENDED_PARAMS)
SETTINGS = [
    ("kg0.2", {"target_kg": 0.2}),
    ("kg1", {"target_kg": 1.0}),
    ("q8", {"quality": 8.0}),
    ("q12", {"quality": 12.0}),
    ("step1e-3", {"step": 1e-3}),
    ("bpvf1", {"target_bpvf": 1.0}),
    ("bpvf12", {"target_bpvf": 12.0}),  # what the small fixtures' side information leaves room for
    ("dct_q10", {"quality": 10.0, "temporal": "dct"}),
    ("none_q10", {"quality": 10.0, "temporal": "none"}),
    ("default_params_kg0.5", {"target_kg": 0.5, "params": "default"}),
    ("f4_motion_kg0.3", {"target_kg": 0.3, "fragment_frames": 4, "boundaries": "motion"}),
    ("f16_motion_kg0.3", {"target_kg": 0.3, "fragment_frames": 16, "boundaries": "motion"}),
    ("f16_scope_fragment_kg0.3", {"target_kg": 0.3, "fragment_frames": 16, "rate_scope": "fragment"}),
    ("f16_bpvf2", {"target_bpvf": 2.0, "fragment_frames": 16}),
    ("f16_q11_noshapes_noklt", {"quality": 11.0, "fragment_frames": 16, "shapes": 0, "klt_search": False}),
    ("f16_workers2_kg0.3", {"target_kg": 0.3, "fragment_frames": 16, "workers": 2}),
    ("exact_attributes_q10", {"quality": 10.0, "exact_attributes": True}),
]
#: Folders are also compressed by the pipeline (the CLI's path: streamed from the frame files).
PIPELINE_SETTINGS = [("pipeline_f16_kg0.3", {"target_kg": 0.3, "fragment_frames": 16})]

WORKER = r"""
import hashlib, json, sys, tempfile, os
import numpy as np
from meshlab_motion import codec, pipeline
from meshlab_motion.exchange import load_sequence
from meshlab_motion.method import Params
RECOMMENDED_PARAMS = codec.RECOMMENDED_PARAMS
NEW = hasattr(codec, "EncodeOptions")
spec, settings, pipe = sys.argv[1], json.loads(sys.argv[2]), json.loads(sys.argv[3])
if spec.startswith("golden:"):
    sys.path.insert(0, sys.argv[4])
    import make_golden
    anim = {"wave": make_golden.golden_animation, "quads": make_golden.quad_animation}[spec[7:]]()
else:
    anim = load_sequence(spec)
def digest(data, frames):
    return [len(data), hashlib.sha256(data).hexdigest(), hashlib.sha256(frames.tobytes()).hexdigest()]
out = {}
for tag, kw in settings:
    kw = dict(kw)
    p = Params() if kw.pop("params", None) == "default" else Params(**RECOMMENDED_PARAMS)
    try:
        if NEW:
            data = codec.encode_animation(anim, p, codec.EncodeOptions(**kw))
        else:
            exact = kw.pop("exact_attributes", False)
            data = codec.encode_animation(anim, p, exact_attributes=exact, **kw)
    except Exception as exc:
        out[tag] = [0, "refused: " + str(exc), ""]
        continue
    out[tag] = digest(data, codec.decode_bytes(data).animation.frames)
if not spec.startswith("golden:") and os.path.isdir(spec):
    for tag, kw in pipe:
        path = os.path.join(tempfile.mkdtemp(), "out.mmc")
        if NEW:
            pipeline.compress(spec, path, options=codec.EncodeOptions(**kw))
        else:
            pipeline.compress(spec, path, encode_options=kw)
        data = open(path, "rb").read()
        out[tag] = digest(data, codec.decode_bytes(data).animation.frames)
print(json.dumps(out))
"""


def encode_all(pkg_root: Path, spec: str) -> dict:
    res = subprocess.run(
        [sys.executable, "-c", WORKER, spec, json.dumps(SETTINGS), json.dumps(PIPELINE_SETTINGS),
         str(ROOT / "tests" / "golden")],
        env={"PYTHONPATH": str(pkg_root), "PATH": "/usr/bin:/bin", "OMP_NUM_THREADS": "1"},
        cwd=str(pkg_root),  # `python -c` puts the current folder first on sys.path
        capture_output=True, text=True,
    )
    if res.returncode:
        raise SystemExit(f"{spec} ({pkg_root}):\n{res.stderr}")
    return json.loads(res.stdout)


def sequences(tmp: Path, data: Path = DATA) -> dict[str, str]:
    """Every sequence by name: a path, or ``golden:NAME`` for the golden-file animations (``data``:
    the folder holding ``horse-gallop`` and ``cow``)."""
    seqs = {"horse": data / "horse-gallop", "cow": data / "cow", "creature": ROOT / "samples" / "creature"}
    gen = tmp / "generated-60x12-seed3"
    seqs["generated"] = gen
    for name in ("quads", "tris", "vcolor"):
        seqs[f"blender-{name}"] = FIXTURES / f"blender-{name}"
    seqs["blender-usd"] = next((FIXTURES / "blender-usd").glob("*.usd*"), FIXTURES / "blender-usd")
    seqs["blender-gltf"] = FIXTURES / "blender-gltf" / "anim.glb"
    out = {k: str(v) for k, v in seqs.items()}
    out["wave"], out["quads"] = "golden:wave", "golden:quads"
    return out


QUICK = ["creature", "generated", "blender-quads", "blender-tris", "blender-vcolor", "blender-usd",
         "blender-gltf", "wave", "quads"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rev", required=True, help="git revision to compare with (e.g. the merge base)")
    ap.add_argument("--sequences", nargs="+", default=None, help="names (default: all)")
    ap.add_argument("--quick", action="store_true", help="the small sequences only (no horse, cow)")
    ap.add_argument("--data", type=Path, default=DATA,
                    help="folder holding horse-gallop and cow (default: ../shared/data beside the repo)")
    args = ap.parse_args(argv)
    tmp = Path(tempfile.mkdtemp(prefix="mm-same-"))
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", args.rev, "meshlab_motion"],
                             capture_output=True, check=True).stdout
    subprocess.run(["tar", "-x", "-C", str(tmp)], input=archive, check=True)
    seqs = sequences(tmp, args.data)
    names = args.sequences or (QUICK if args.quick else list(seqs))
    if "generated" in names:
        subprocess.run([sys.executable, str(ROOT / "samples" / "make_sample.py"), "--out", seqs["generated"],
                        "--frames", "60", "--freq", "12", "--seed", "3"], check=True, capture_output=True)
    bad = 0
    for name in names:
        spec = seqs[name]
        if not spec.startswith("golden:") and not Path(spec).exists():
            print(f"{name}: {spec} not present, skipped")
            continue
        old, new = encode_all(tmp, spec), encode_all(ROOT, spec)
        for tag in old:
            same_file, same_frames = old[tag][1] == new[tag][1], old[tag][2] == new[tag][2]
            bad += not (same_file and same_frames)
            if old[tag][1].startswith("refused"):
                print(f"{name} {tag}: {'same refusal' if same_file else 'DIFFERENT'}: {old[tag][1]}")
                continue
            change = 100 * (new[tag][0] / old[tag][0] - 1)
            was = "" if same_file else f" ({args.rev}: {old[tag][0]}, {change:+.3f} %)"
            print(f"{name} {tag}: {new[tag][0]} bytes{was}, file {'same' if same_file else 'DIFFERENT'}, "
                  f"decoded frames {'same' if same_frames else 'DIFFERENT'}", flush=True)
    print(f"{'all identical' if not bad else f'{bad} differ'} (against {args.rev}, "
          f"sha256 {hashlib.sha256(archive).hexdigest()[:12]} of its package)")
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())
