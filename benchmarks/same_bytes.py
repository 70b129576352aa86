"""Check that the working tree writes the same ``.mmc`` bytes (and decodes the same frames) as a
committed revision, on real and generated sequences at several rates (issue 10: speed-ups must not
change the files).

```
.venv/bin/python benchmarks/same_bytes.py --rev 569a45c                 # horse, cow, a generated one
.venv/bin/python benchmarks/same_bytes.py --rev 569a45c --sequences horse
```

The revision's package is taken from a clean ``git archive`` into a temporary folder; each side
encodes in its own subprocess. Exit status 0 when every file and every decoded array is identical.
"""

from __future__ import annotations

import argparse
import hashlib
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / ".." / "shared" / "data"

#: (tag, encode_animation keywords; "params": "default" for Params(), else RECOMMENDED_PARAMS)
SETTINGS = [
    ("kg0.2", {"target_kg": 0.2}),
    ("kg1", {"target_kg": 1.0}),
    ("q8", {"quality": 8.0}),
    ("q12", {"quality": 12.0}),
    ("bpvf1", {"target_bpvf": 1.0}),
    ("dct_q10", {"quality": 10.0, "temporal": "dct"}),
    ("default_params_kg0.5", {"target_kg": 0.5, "params": "default"}),
]

WORKER = r"""
import hashlib, json, sys
import numpy as np
from meshlab_motion import codec
try:  # this tree, or a revision from before the io/pipeline split
    from meshlab_motion.exchange import load_sequence
    from meshlab_motion.method import Params
except ImportError:
    from meshlab_motion.io import load_sequence
    from meshlab_motion.pipeline import Params
from meshlab_motion.codec.encode import RECOMMENDED_PARAMS
path, settings = sys.argv[1], json.loads(sys.argv[2])
anim = load_sequence(path)
out = {}
for tag, kw in settings:
    kw = dict(kw)
    p = Params() if kw.pop("params", None) == "default" else Params(**RECOMMENDED_PARAMS)
    data = codec.encode_animation(anim, p, **kw)
    frames = codec.decode_bytes(data).animation.frames
    out[tag] = [len(data), hashlib.sha256(data).hexdigest(), hashlib.sha256(frames.tobytes()).hexdigest()]
print(json.dumps(out))
"""


def encode_all(pkg_root: Path, seq: Path) -> dict:
    import json

    res = subprocess.run(
        [sys.executable, "-c", WORKER, str(seq), json.dumps(SETTINGS)],
        env={"PYTHONPATH": str(pkg_root), "PATH": "/usr/bin:/bin"},
        cwd=str(pkg_root),  # `python -c` puts the current folder first on sys.path
        capture_output=True, text=True, check=True,
    )
    return json.loads(res.stdout)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rev", required=True, help="git revision to compare with (e.g. the merge base)")
    ap.add_argument("--sequences", nargs="+", default=["horse", "cow", "generated"])
    args = ap.parse_args(argv)
    tmp = Path(tempfile.mkdtemp(prefix="mm-same-"))
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", args.rev, "meshlab_motion"],
                             capture_output=True, check=True).stdout
    subprocess.run(["tar", "-x", "-C", str(tmp)], input=archive, check=True)
    seqs = {"horse": DATA / "horse-gallop", "cow": DATA / "cow"}
    if "generated" in args.sequences:
        gen = tmp / "generated-60x12-seed3"
        subprocess.run([sys.executable, str(ROOT / "samples" / "make_sample.py"), "--out", str(gen),
                        "--frames", "60", "--freq", "12", "--seed", "3"], check=True, capture_output=True)
        seqs["generated"] = gen
    bad = 0
    for name in args.sequences:
        seq = seqs[name].resolve()
        if not seq.is_dir():
            print(f"{name}: {seq} not present, skipped")
            continue
        old, new = encode_all(tmp, seq), encode_all(ROOT, seq)
        for tag, _ in SETTINGS:
            same_file, same_frames = old[tag][1] == new[tag][1], old[tag][2] == new[tag][2]
            bad += not (same_file and same_frames)
            change = 100 * (new[tag][0] / old[tag][0] - 1)
            was = "" if same_file else f" ({args.rev}: {old[tag][0]}, {change:+.3f} %)"
            print(f"{name} {tag}: {new[tag][0]} bytes{was}, file {'same' if same_file else 'DIFFERENT'}, "
                  f"decoded frames {'same' if same_frames else 'DIFFERENT'}")
    print(f"{'all identical' if not bad else f'{bad} differ'} (against {args.rev}, "
          f"sha256 {hashlib.sha256(archive).hexdigest()[:12]} of its package)")
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())
