"""``meshlab-motion formats``: every file format (read, write, installed or not, the extra that enables
it) and every optional job, from the format registry (``exchange.formats``) and the extras table
(``extras.EXTRAS``)."""

from __future__ import annotations

import json

from ..exchange import format_rows
from ..extras import EXTRAS, installed


def extra_rows() -> list[dict]:
    """One row per extra: ``name``, ``packages``, ``enables``, ``installed`` (every module imports)."""
    return [
        {"name": e.name, "packages": list(e.packages), "enables": e.enables,
         "installed": all(installed(m) for m in e.modules)}
        for e in EXTRAS.values()
    ]


def formats_text(formats: list[dict], extras: list[dict]) -> str:
    """The table ``meshlab-motion formats`` prints."""
    yes = {True: "yes", False: "-"}
    lines = [f"{'format':<11}{'suffixes':<19}{'read':<6}{'write':<7}installed"]
    for r in formats:
        if r["extra"] is None:
            state = "yes (core)"
        elif r["installed"]:
            state = f"yes ({r['package']}, [{r['extra']}])"
        else:
            state = f"no: pip install 'meshlab-motion[{r['extra']}]' ({r['package']})"
        suffixes = " ".join(r["suffixes"])
        lines.append(f"{r['name']:<11}{suffixes:<19}{yes[r['read']]:<6}{yes[r['write']]:<7}{state}")
        if r["note"]:
            lines.append(f"{'':<11}{r['note']}")
    lines += ["", f"{'extra':<10}{'installed':<11}enables"]
    for e in extras:
        state = "yes" if e["installed"] else "no"
        lines.append(f"{e['name']:<10}{state:<11}{e['enables']} ({', '.join(e['packages'])})")
    missing = [e["name"] for e in extras if not e["installed"]]
    if missing:
        lines.append(f"install the rest: pip install 'meshlab-motion[{','.join(missing)}]'")
    return "\n".join(lines)


def run_formats(args) -> int:
    formats, extras = format_rows(), extra_rows()
    if args.json:
        print(json.dumps({"formats": formats, "extras": extras}, indent=2))
    else:
        print(formats_text(formats, extras))
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "formats", help="list the file formats and optional jobs: installed or not, and the extra to install",
        description="Every file format meshlab-motion reads or writes, whether what it needs is installed, "
                    "and the extra that installs it (pip install 'meshlab-motion[usd]'); then every "
                    "optional job (view/render, MeshLab filters, MP4, the window, Dask).",
    )
    p.add_argument("--json", action="store_true", help="print the tables as JSON")
    p.set_defaults(func=run_formats)
