"""Materials between formats: one plain description, written as a ``.mtl`` text and read back from one.

A reader of a format with its own materials (USD's UsdPreviewSurface shaders, glTF's PBR materials)
describes each material as a dict (:func:`material`): ``name``, ``base_color`` (linear RGBA),
``metallic``, ``roughness``, ``emissive`` (RGB), ``base_color_texture`` (the texture's file reference
as the file names it, or ``None``). :func:`mtl_text` turns them into the ``.mtl`` library that the
sequence carries (``Surface.materials``), so the OBJ writer writes it beside the frames and the
compressed file stores it; the USD and glTF writers turn a ``.mtl`` back into their own materials
with :func:`parse_mtl`. The ``.mtl`` is written as Blender 5.0.1's OBJ exporter writes one (``Ns``
from the roughness, ``Kd`` the base colour, ``Ks 0.5``, ``Ke``, ``Ni 1.5``, ``d`` the alpha,
``illum 2``/``3`` for metals, ``map_Kd``), plus the PBR lines ``Pr`` (roughness) and ``Pm``
(metallic) that Blender's importer reads.
"""

from __future__ import annotations

import math
import re

__all__ = ["material", "mtl_text", "parse_mtl"]


def material(name: str, base_color=(0.8, 0.8, 0.8, 1.0), *, metallic: float = 0.0, roughness: float = 0.5,
             emissive=(0.0, 0.0, 0.0), base_color_texture: str | None = None) -> dict:
    """One material description (see the module docstring); colours are clipped to [0, 1]."""
    bc = [min(max(float(x), 0.0), 1.0) for x in list(base_color)[:4]]
    bc += [1.0] * (4 - len(bc))
    return {
        "name": str(name),
        "base_color": bc,
        "metallic": min(max(float(metallic), 0.0), 1.0),
        "roughness": min(max(float(roughness), 0.0), 1.0),
        "emissive": [min(max(float(x), 0.0), 1.0) for x in list(emissive)[:3]],
        "base_color_texture": None if not base_color_texture else str(base_color_texture),
    }


def _f(x: float) -> str:
    return f"{x:.6f}"


def mtl_text(materials, source: str = "") -> bytes:
    """The ``.mtl`` library of ``materials`` (dicts of :func:`material`), in the order given."""
    lines = [f"# meshlab-motion MTL File{': materials of ' + source if source else ''}", ""]
    for m in materials:
        r, g, b, a = m["base_color"]
        ns = 1000.0 * (1.0 - m["roughness"]) ** 2  # what Blender writes for its roughness
        lines += [
            f"newmtl {m['name']}",
            f"Ns {_f(ns)}",
            "Ka 1.000000 1.000000 1.000000",
            f"Kd {_f(r)} {_f(g)} {_f(b)}",
            "Ks 0.500000 0.500000 0.500000",
            "Ke " + " ".join(_f(x) for x in m["emissive"]),
            "Ni 1.500000",
            f"d {_f(a)}",
            f"illum {3 if m['metallic'] > 0 else 2}",
            f"Pr {_f(m['roughness'])}",
            f"Pm {_f(m['metallic'])}",
        ]
        if m.get("base_color_texture"):
            lines.append(f"map_Kd {m['base_color_texture']}")
        lines.append("")
    return ("\n".join(lines)).encode("utf-8")


def _texture_path(rest: str) -> str:
    """The file of a ``map_*`` line, options (``-s 1 1 1``, ``-bm 0.5``, ...) skipped."""
    toks = rest.split()
    i = 0
    while i < len(toks) and toks[i].startswith("-") and len(toks[i]) > 1:
        i += 1
        while i < len(toks) and re.fullmatch(r"[-+]?[0-9.]+", toks[i]):
            i += 1
    return " ".join(toks[i:])


def parse_mtl(texts) -> dict[str, dict]:
    """Material descriptions ``{name: material dict}`` from ``.mtl`` texts (bytes, in order; the first
    definition of a name wins). ``Kd``, ``d`` (or ``Tr``), ``Pr`` (else from ``Ns`` as Blender
    writes it), ``Pm``, ``Ke``, ``map_Kd`` are read; other statements are ignored."""
    out: dict[str, dict] = {}
    for text in texts:
        cur = None
        for raw in bytes(text).decode("utf-8", "replace").splitlines():
            line = raw.split("#", 1)[0].strip() if not raw.lstrip().startswith("map_") else raw.strip()
            if not line:
                continue
            kw, _, rest = line.partition(" ")
            rest = rest.strip()
            if kw == "newmtl":
                cur = None if rest in out else {"name": rest, "ns": None, "pr": None}
                if cur is not None:
                    out[rest] = cur
                continue
            if cur is None:
                continue
            vals = rest.split()
            try:
                if kw == "Kd" and len(vals) >= 3:
                    cur["kd"] = [float(v) for v in vals[:3]]
                elif kw == "d" and vals:
                    cur["d"] = float(vals[0])
                elif kw == "Tr" and vals:
                    cur.setdefault("d", 1.0 - float(vals[0]))
                elif kw == "Ns" and vals:
                    cur["ns"] = float(vals[0])
                elif kw == "Pr" and vals:
                    cur["pr"] = float(vals[0])
                elif kw == "Pm" and vals:
                    cur["pm"] = float(vals[0])
                elif kw == "Ke" and len(vals) >= 3:
                    cur["ke"] = [float(v) for v in vals[:3]]
                elif kw == "map_Kd":
                    cur["map_kd"] = _texture_path(rest)
            except ValueError:
                continue
    result = {}
    for name, c in out.items():
        rough = c["pr"]
        if rough is None:
            rough = 1.0 - math.sqrt(min(max(c["ns"], 0.0), 1000.0) / 1000.0) if c["ns"] is not None else 0.5
        result[name] = material(
            name, [*c.get("kd", [0.8, 0.8, 0.8]), c.get("d", 1.0)], metallic=c.get("pm", 0.0),
            roughness=rough, emissive=c.get("ke", [0.0, 0.0, 0.0]), base_color_texture=c.get("map_kd"),
        )
    return result
