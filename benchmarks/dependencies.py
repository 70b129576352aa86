"""Which dependencies are core and which are extras, from measurement (issue 16, item 7).

For every third-party package meshlab-motion imports: its installed size, the size of what it pulls in
beyond the core's own closure (from the environment's metadata), the time to import it in a fresh
process (median of ``--repeat`` runs), and the commands that need it. Writes
``benchmarks/results/dependencies.json`` and ``.md``.

```
.venv/bin/python benchmarks/dependencies.py            # the environment this runs in
```

Import times depend on the machine's load and its disk cache (a first import after boot is slower);
the sizes do not.
"""

from __future__ import annotations

import argparse
import importlib.metadata as md
import json
import os
import re
import statistics
import subprocess
import sys
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from meshlab_motion.extras import EXTRAS  # noqa: E402

#: (distribution, module imported, who needs it); the core's are those of pyproject's dependencies
PACKAGES = [
    ("numpy", "numpy", "everything"),
    ("scipy", "scipy.sparse", "everything (Laplacians, eigenbases, DCT)"),
    ("scikit-learn", "sklearn.cluster", "the analysis (k-means of frames and vertices)"),
    ("constriction", "constriction", "the codec's entropy coder"),
    ("threadpoolctl", "threadpoolctl", "the codec (BLAS threads)"),
    ("platformdirs", "platformdirs", "the basis cache's folder"),
    ("tqdm", "tqdm", "progress bars"),
    ("plyfile", "plyfile", "reading PLY frames"),
    ("matplotlib", "matplotlib.pyplot", "compress --report, render, annotate: the per-frame KG plot"),
    ("imageio", "imageio.v2", "render: GIF/PNG; the viewer's screenshots"),
    ("pillow", "PIL.Image", "render: the overlays' text"),
    ("pymeshlab", "pymeshlab", "filters/*.py, meshset, binary OFF"),
    ("open3d", "open3d", "view, render"),
    ("imageio-ffmpeg", "imageio_ffmpeg", "render -o x.mp4, the window's MP4"),
    ("usd-core", "pxr.Usd", ".usd .usda .usdc"),
    ("pygltflib", "pygltflib", ".glb .gltf"),
    ("alembic3d", "alembic3d", ".abc"),
    ("dask", "distributed", "--scheduler"),
    ("polyscope", "polyscope", "gui"),
    ("DracoPy", "DracoPy", "benchmarks/baselines.py and its tests only"),
]


def _name(requirement: str) -> str:
    return re.split(r"[<>=!~\[; ]", requirement, maxsplit=1)[0].lower().replace("_", "-")


def _size(dist) -> int:
    total = 0
    for f in dist.files or ():
        try:
            total += Path(dist.locate_file(f)).stat().st_size
        except OSError:
            pass
    return total


def _closure(roots) -> set[str]:
    seen, todo = set(), [_name(r) for r in roots]
    while todo:
        n = todo.pop()
        if n in seen:
            continue
        try:
            d = md.distribution(n)
        except md.PackageNotFoundError:
            continue
        seen.add(n)
        todo += [_name(r) for r in (d.requires or []) if "extra ==" not in r]
    return seen


def _mb(names) -> float:
    return round(sum(_size(md.distribution(n)) for n in names) / 1e6, 1)


def _import_seconds(module: str, repeat: int) -> float | None:
    times = []
    for _ in range(repeat):
        r = subprocess.run(
            [sys.executable, "-c", f"import time; t = time.perf_counter(); import {module}; "
                                   "print(time.perf_counter() - t)"],
            capture_output=True, text=True, env={**os.environ, "DISPLAY": ""},
        )
        if r.returncode:
            return None
        times.append(float(r.stdout.strip().splitlines()[-1]))
    return round(statistics.median(times), 3)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "dependencies")
    args = ap.parse_args()
    import tomllib

    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    core_names = [_name(r) for r in project["dependencies"]]
    core = _closure(core_names)
    extra_of = {_name(r): e.name for e in EXTRAS.values() for r in e.requirements}
    rows = []
    for dist, module, need in PACKAGES:
        try:
            version = md.version(dist)
        except md.PackageNotFoundError:
            rows.append({"package": dist, "installed": False})
            continue
        own = _closure([dist])
        rows.append({
            "package": dist, "version": version, "module": module, "needed_by": need,
            "where": "core" if _name(dist) in core_names else f"[{extra_of.get(_name(dist), 'dev')}]",
            "mb": _mb([_name(dist)]), "mb_beyond_core": _mb(own - core),
            "import_s": _import_seconds(module, args.repeat),
        })
        print(rows[-1], flush=True)
    load = os.getloadavg()
    result = {"core_closure_mb": _mb(core), "core_closure": sorted(core), "packages": rows,
              "load_average": [round(x, 2) for x in load], "cpus": os.cpu_count(),
              "python": sys.version.split()[0]}
    args.out.with_suffix(".json").write_text(json.dumps(result, indent=1) + "\n")
    lines = [
        "# Dependencies: core or extra, by measurement",
        "",
        f"`benchmarks/dependencies.py` (Python {result['python']}, {result['cpus']} CPUs, load average "
        f"{load[0]:.1f} while it ran: import times are those of a loaded machine; sizes are exact). "
        f"The core and what it pulls in: {result['core_closure_mb']} MB installed.",
        "",
        "| package | where | needed by | MB | MB beyond the core | import s |",
        "|---|---|---|--:|--:|--:|",
    ]
    for r in rows:
        if not r.get("installed", True):
            lines.append(f"| {r['package']} | not installed here | | | | |")
            continue
        lines.append(f"| {r['package']} {r['version']} | {r['where']} | {r['needed_by']} | {r['mb']} | "
                     f"{r['mb_beyond_core']} | {r['import_s']} |")
    every = _closure([r for e in EXTRAS.values() for r in e.requirements]) - core
    reading = (
        f"Every extra together adds {_mb(every)} MB to the core's {result['core_closure_mb']} MB. The core "
        "is what `compress`, `decompress`, `info`, `validate`, `batch` and `annotate` need on OBJ/PLY/OFF "
        "frames and point caches, with the report's plot (matplotlib: its plot is part of `compress "
        "--report`, the README's demo) and GIF/PNG images (imageio, pillow). Each extra serves one job or "
        "one format and is large (open3d with its Dash/Jupyter closure is the largest by far, then "
        "pymeshlab, usd-core, the ffmpeg binary, alembic3d) or slow to import (Dask's `distributed`); "
        "pygltflib is small but stays an extra like every other one-file format, so `formats` reads the "
        "same for all of them. `scripts/bootstrap.sh demo|test` installs `.[dev]`, which holds every "
        "extra: the design card's pymeshlab and open3d stay available through the README's two commands."
    )
    lines += ["", "## Reading", "", *textwrap.wrap(reading, 105)]
    args.out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
