"""A batch of bad inputs for every reader (issue 15): each case writes its input under a folder and returns
``(argv_input, extra_args, name)``: what ``compress`` / ``validate`` take, and the file the error line
must name. Used by ``test_reader_damage.py`` (every case: exit status 2 and one line naming the file, or
a correct read) and runnable as a probe over the CLI in forked children (``python tests/bad_inputs.py``).

Kinds: structural damage, wrong types, huge counts in small files, NaN/inf, empty files, binary garbage,
non-UTF-8 bytes and names, truncated binary buffers; for OBJ/PLY/OFF frame folders (frame 2 of three is
the bad one), the ``.mtl`` reader, glTF (.gltf/.glb), USD (.usda/.usdc/.usdz) and PC2/MDD.
"""

# ruff: noqa: E501  (a table of byte strings, one case a line)
from __future__ import annotations

import base64
import io
import json
import os
import struct
import zipfile
from pathlib import Path

import numpy as np

DATA = Path(__file__).resolve().parent / "data"
GOOD_OBJ = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 {z}\nf 1 2 3\nf 2 4 3\n"
GARBAGE = np.random.default_rng(15).integers(0, 256, 4096, dtype=np.uint8).tobytes()
CASES: dict = {}


def case(name):
    def register(fn):
        CASES[name] = fn
        return fn

    return register


def _frames(root: Path, bad: bytes, suffix: str = ".obj", good=None) -> tuple:
    """Three frames m0001..m0003 in ``root/frames``; frame 2 holds ``bad``."""
    src = root / "frames"
    src.mkdir(parents=True)
    for k in (1, 2, 3):
        body = bad if k == 2 else (good(k) if good else GOOD_OBJ.format(z=0.1 * k).encode())
        (src / f"m{k:04d}{suffix}").write_bytes(body)
    return str(src), [], f"m0002{suffix}"


# ------------------------------------------------------------------ OBJ and its .mtl
OBJ_BAD = {
    "obj empty file": b"",
    "obj binary garbage": GARBAGE,
    "obj NUL bytes": GOOD_OBJ.format(z=0.2).encode().replace(b"\n", b"\0\n", 3),
    "obj non-UTF-8 bytes in a vertex": b"v 0 0 0\nv 1 \xff\xfe 0\nv 0 1 0\nv 1 1 0.2\nf 1 2 3\nf 2 4 3\n",
    "obj nan coordinate": GOOD_OBJ.format(z="nan").encode(),
    "obj inf coordinate": GOOD_OBJ.format(z="-inf").encode(),
    "obj coordinate overflowing to inf": GOOD_OBJ.format(z="1e400").encode(),
    "obj two coordinates": b"v 0 0 0\nv 1 0\nv 0 1 0\nv 1 1 0.2\nf 1 2 3\nf 2 4 3\n",
    "obj word coordinates": b"v 0 0 0\nv one 0 0\nv 0 1 0\nv 1 1 0.2\nf 1 2 3\nf 2 4 3\n",
    "obj face of two corners": b"v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0.2\nf 1 2\nf 2 4 3\n",
    "obj face index 0": b"v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0.2\nf 0 2 3\nf 2 4 3\n",
    "obj negative index beyond": b"v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0.2\nf -9 2 3\nf 2 4 3\n",
    "obj fractional index": b"v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0.2\nf 1.5 2 3\nf 2 4 3\n",
    "obj word in a face": b"v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0.2\nf 1//x 2 3\nf 2 4 3\n",
    "obj uv index beyond": b"v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0.2\nvt 0 0\nf 1/1 2/7 3/1\nf 2/1 4/1 3/1\n",
    "obj nan texture coordinate": b"v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0.2\nvt nan 0\nf 1/1 2/1 3/1\nf 2/1 4/1 3/1\n",
    "obj normal of words": b"v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0.2\nvn a b c\nf 1//1 2//1 3//1\nf 2 4 3\n",
    "obj only comments": b"# nothing here\n# at all\n",
    "obj one 2 MB line": b"v 0 0 0 " + b"1 " * 1_000_000 + b"\n" + GOOD_OBJ.format(z=0.2).encode(),
    "obj non-UTF-8 usemtl name": b"v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0.2\nusemtl m\xe9tal\nf 1 2 3\nf 2 4 3\n",
}
for _name, _bad in OBJ_BAD.items():
    CASES[_name] = (lambda bad: lambda root: _frames(root, bad))(_bad)


def _with_mtl(root: Path, mtl: bytes | None, lib: bytes = b"m.mtl", *, make_dir=False) -> tuple:
    src = root / "frames"
    src.mkdir(parents=True)
    for k in (1, 2, 3):
        (src / f"m{k:04d}.obj").write_bytes(b"mtllib " + lib + b"\nusemtl red\n" + GOOD_OBJ.format(z=0.1 * k).encode())
    target = os.fsencode(src) + b"/" + lib
    if make_dir:
        os.mkdir(target)
    elif mtl is not None:
        with open(target, "wb") as fh:
            fh.write(mtl)
    return str(src), [], os.fsdecode(lib)


MTL_BAD = {
    "mtl binary garbage": GARBAGE,
    "mtl non-UTF-8 bytes": b"newmtl red\nKd 1 0 0\nmap_Kd t\xff\xfe.png\n",
    "mtl nan colour": b"newmtl red\nKd nan 0 0\nNs inf\n",
    "mtl words for a colour": b"newmtl red\nKd red green blue\n",
    "mtl newmtl without a name": b"newmtl\nKd 1 0 0\n",
    "mtl empty file": b"",
}
for _name, _bad in MTL_BAD.items():
    CASES[_name] = (lambda bad: lambda root: _with_mtl(root, bad))(_bad)
CASES["mtl library is a folder"] = lambda root: _with_mtl(root, None, make_dir=True)
CASES["mtl library name not UTF-8"] = lambda root: _with_mtl(root, b"newmtl red\nKd 1 0 0\n", lib=b"m\xff.mtl")


# ------------------------------------------------------------------ PLY
def _ply_frame(k: int, fmt="ascii") -> bytes:
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0.1 * k]], np.float32)
    head = (f"ply\nformat {fmt} 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\n"
            "element face 2\nproperty list uchar int vertex_indices\nend_header\n").encode()
    if fmt == "ascii":
        body = "".join(" ".join(map(repr, p.tolist())) + "\n" for p in v) + "3 0 1 2\n3 1 3 2\n"
        return head + body.encode()
    faces = struct.pack("<B3i", 3, 0, 1, 2) + struct.pack("<B3i", 3, 1, 3, 2)
    return head + v.astype("<f4").tobytes() + faces


def _ply(root, bad):
    return _frames(root, bad, ".ply", good=_ply_frame)


def _ply_header(vertex: str = "4", face: str = "2", fmt="binary_little_endian", props=None) -> bytes:
    props = props or "property float x\nproperty float y\nproperty float z\n"
    return (f"ply\nformat {fmt} 1.0\nelement vertex {vertex}\n{props}element face {face}\n"
            "property list uchar int vertex_indices\nend_header\n").encode()


_BIN = _ply_frame(2, "binary_little_endian")
_BODY = _BIN[_BIN.index(b"end_header\n") + 11 :]
PLY_BAD = {
    "ply empty file": b"",
    "ply binary garbage": GARBAGE,
    "ply 2**31 vertices in a small file": _ply_header(vertex=str(2**31)) + _BODY,
    "ply 2**62 faces in a small file": _ply_header(face=str(2**62)) + _BODY,
    "ply negative vertex count": _ply_header(vertex="-4") + _BODY,
    "ply word vertex count": _ply_header(vertex="four") + _BODY,
    "ply truncated binary buffer": _BIN[:-7],
    "ply list count 255 near the end": _ply_header() + _BODY[:48] + b"\xff" + _BODY[49:],
    "ply face index beyond": _ply_header() + _BODY[:48] + struct.pack("<B3i", 3, 0, 1, 2**31 - 1) + _BODY[61:],
    "ply negative face index": _ply_header() + _BODY[:48] + struct.pack("<B3i", 3, 0, -2, 2) + _BODY[61:],
    "ply nan in a binary float": _ply_header() + struct.pack("<f", float("nan")) + _BODY[4:],
    "ply unknown format": _ply_header(fmt="binary_middle_endian") + _BODY,
    "ply no end_header": _ply_header()[: -len(b"end_header\n")] + _BODY,
    "ply unknown property type": _ply_header(props="property float x\nproperty quux y\nproperty float z\n") + _BODY,
    "ply no z property": _ply_header(props="property float x\nproperty float y\n") + _BODY,
    "ply ascii with too few values": _ply_header(fmt="ascii") + b"0 0 0\n1 0\n",
    "ply ascii words": _ply_header(fmt="ascii") + b"0 0 0\n1 0 0\n0 1 0\n1 1 x\n3 0 1 2\n3 1 3 2\n",
    "ply non-UTF-8 header": _ply_header().replace(b"element face", b"comment \xff\xfe\nelement face") + _BODY,
}
for _name, _bad in PLY_BAD.items():
    CASES[_name] = (lambda bad: lambda root: _ply(root, bad))(_bad)


# ------------------------------------------------------------------ OFF
def _off_frame(k: int) -> bytes:
    return f"OFF\n4 2 0\n0 0 0\n1 0 0\n0 1 0\n1 1 {0.1 * k}\n3 0 1 2\n3 1 3 2\n".encode()


OFF_BAD = {
    "off empty file": b"",
    "off binary garbage": GARBAGE,
    "off 2**40 vertices in a small file": b"OFF\n1099511627776 2 0\n0 0 0\n1 0 0\n0 1 0\n1 1 0\n3 0 1 2\n3 1 3 2\n",
    "off negative counts": b"OFF\n-4 -2 0\n0 0 0\n",
    "off missing counts": b"OFF\n",
    "off word counts": b"OFF\nfour two 0\n",
    "off face of 10**9 corners": b"OFF\n4 2 0\n0 0 0\n1 0 0\n0 1 0\n1 1 0\n1000000000 0 1 2\n3 1 3 2\n",
    "off face of 0 corners": b"OFF\n4 2 0\n0 0 0\n1 0 0\n0 1 0\n1 1 0\n0\n3 1 3 2\n",
    "off face index beyond": b"OFF\n4 2 0\n0 0 0\n1 0 0\n0 1 0\n1 1 0\n3 0 1 9\n3 1 3 2\n",
    "off nan coordinate": b"OFF\n4 2 0\n0 0 0\n1 0 0\nnan 1 0\n1 1 0\n3 0 1 2\n3 1 3 2\n",
    "off truncated": b"OFF\n4 2 0\n0 0 0\n1 0 0\n0 1",
    "off binary OFF": b"OFF BINARY\n" + struct.pack(">iii", 4, 2, 0) + b"\0" * 12,
    "off non-UTF-8": b"OFF\n4 2 0\n0 0 0\n1 0 0\n0 1 0\n1 1 \xff\n3 0 1 2\n3 1 3 2\n",
}
for _name, _bad in OFF_BAD.items():
    CASES[_name] = (lambda bad: lambda root: _frames(root, bad, ".off", good=_off_frame))(_bad)


# ------------------------------------------------------------------ glTF
def _glb_parts():
    data = (DATA / "blender-gltf" / "anim.glb").read_bytes()
    (jlen,) = struct.unpack_from("<I", data, 12)
    return json.loads(data[20 : 20 + jlen]), data[20 + jlen :]


def _glb(doc, rest) -> bytes:
    js = json.dumps(doc).encode()
    js += b" " * (-len(js) % 4)
    body = struct.pack("<II", len(js), 0x4E4F534A) + js + rest
    return struct.pack("<4sII", b"glTF", 2, 12 + len(body)) + body


def _position(doc):
    return doc["accessors"][doc["meshes"][0]["primitives"][0]["attributes"]["POSITION"]]


def _one_file(root: Path, name: str, payload: bytes, extra=None) -> tuple:
    root.mkdir(parents=True, exist_ok=True)
    path = root / name
    path.write_bytes(payload)
    return str(path), list(extra or []), name


def _glb_case(name, change):
    def make(root):
        doc, rest = _glb_parts()
        change(doc, rest)
        return _one_file(root, "bad.glb", _glb(doc, rest))

    CASES[name] = make


def _indices(doc):
    return doc["accessors"][doc["meshes"][0]["primitives"][0]["indices"]]


_glb_case("glb position count 2**30", lambda d, r: _position(d).update(count=2**30))
_glb_case("glb index count 2**30", lambda d, r: _indices(d).update(count=2**30))
_glb_case("glb componentType not a type", lambda d, r: _position(d).update(componentType=5127))
_glb_case("glb componentType a string", lambda d, r: _position(d).update(componentType="FLOAT"))
_glb_case("glb type MAT4", lambda d, r: _position(d).update(type="MAT4"))
_glb_case("glb count a string", lambda d, r: _position(d).update(count="many"))
_glb_case("glb count negative", lambda d, r: _position(d).update(count=-3))
_glb_case("glb byteStride 1", lambda d, r: d["bufferViews"][_position(d)["bufferView"]].update(byteStride=1))
_glb_case("glb byteOffset negative", lambda d, r: _position(d).update(byteOffset=-8))
_glb_case("glb accessors not a list", lambda d, r: d.update(accessors={"0": 1}))
_glb_case("glb meshes empty", lambda d, r: d.update(meshes=[]))
_glb_case("glb primitive without POSITION", lambda d, r: d["meshes"][0]["primitives"][0]["attributes"].pop("POSITION"))
_glb_case("glb index beyond the vertices", lambda d, r: _indices(d).update(byteOffset=0, componentType=5125, count=3))
_glb_case("glb buffer uri missing file", lambda d, r: d["buffers"][0].update(uri="missing.bin"))
_glb_case("glb buffer data uri not base64", lambda d, r: d["buffers"][0].update(uri="data:application/octet-stream;base64,@@@"))
_glb_case("glb node mesh index beyond", lambda d, r: d["nodes"][0].update(mesh=99))
_glb_case("glb nan min", lambda d, r: _position(d).update(min=[float("nan")] * 3))


def _glb_raw(name, make_bytes):
    CASES[name] = lambda root: _one_file(root, "bad.glb", make_bytes())


def _glb_bytes():
    return (DATA / "blender-gltf" / "anim.glb").read_bytes()


_glb_raw("glb empty file", lambda: b"")
_glb_raw("glb binary garbage", lambda: GARBAGE)
_glb_raw("glb truncated binary chunk", lambda: _glb_bytes()[: len(_glb_bytes()) // 2])
_glb_raw("glb truncated JSON chunk", lambda: _glb_bytes()[:40])
_glb_raw("glb JSON chunk length 2**32-1", lambda: _glb_bytes()[:12] + struct.pack("<I", 2**32 - 1) + _glb_bytes()[16:])
_glb_raw("glb total length 2**32-1", lambda: _glb_bytes()[:8] + struct.pack("<I", 2**32 - 1) + _glb_bytes()[12:])
_glb_raw("glb JSON not UTF-8", lambda: _glb_bytes()[:20] + b"\xff\xfe" + _glb_bytes()[22:])
_glb_raw("glb JSON a list", lambda: _glb([1, 2, 3], b""))
_glb_raw("glb version 1", lambda: _glb_bytes()[:4] + struct.pack("<I", 1) + _glb_bytes()[8:])


def _gltf_text(name, text: bytes):
    CASES[name] = lambda root: _one_file(root, "bad.gltf", text)


_gltf_text("gltf empty file", b"")
_gltf_text("gltf not JSON", b"{ this is not json")
_gltf_text("gltf non-UTF-8", b'{"asset": {"version": "2.0"}, "x": "\xff\xfe"}')
_gltf_text("gltf JSON a number", b"42")
_gltf_text("gltf no meshes", b'{"asset": {"version": "2.0"}}')
_gltf_text("gltf deeply nested", b"[" * 100000 + b"]" * 100000)


def _gltf_embedded(root):
    doc, rest = _glb_parts()
    (clen,) = struct.unpack_from("<I", rest, 0)
    blob = rest[8 : 8 + clen]
    doc["buffers"][0]["uri"] = "data:application/octet-stream;base64," + base64.b64encode(blob[: len(blob) // 3]).decode()
    return _one_file(root, "short.gltf", json.dumps(doc).encode())


CASES["gltf embedded buffer shorter than declared"] = _gltf_embedded


# ------------------------------------------------------------------ USD
USDA_HEAD = b'#usda 1.0\n(\n    startTimeCode = 1\n    endTimeCode = 2\n)\ndef Mesh "m"\n{\n'


def _usda(name, body: bytes):
    CASES[name] = lambda root: _one_file(root, "bad.usda", USDA_HEAD + body + b"\n}\n")


_usda("usda points of wrong type", b'    int[] faceVertexCounts = [3]\n    int[] faceVertexIndices = [0, 1, 2]\n'
      b'    string points = "abc"\n')
_usda("usda negative face count", b"    int[] faceVertexCounts = [-3, 6]\n    int[] faceVertexIndices = [0, 1, 2]\n"
      b"    point3f[] points = [(0, 0, 0), (1, 0, 0), (0, 1, 0)]\n")
_usda("usda face index beyond", b"    int[] faceVertexCounts = [3]\n    int[] faceVertexIndices = [0, 1, 99]\n"
      b"    point3f[] points = [(0, 0, 0), (1, 0, 0), (0, 1, 0)]\n")
_usda("usda nan points", b"    int[] faceVertexCounts = [3]\n    int[] faceVertexIndices = [0, 1, 2]\n"
      b"    point3f[] points = [(0, 0, 0), (nan, 0, 0), (0, 1, 0)]\n")
_usda("usda counts and indices disagree", b"    int[] faceVertexCounts = [4]\n    int[] faceVertexIndices = [0, 1, 2]\n"
      b"    point3f[] points = [(0, 0, 0), (1, 0, 0), (0, 1, 0)]\n")
_usda("usda no points", b"    int[] faceVertexCounts = [3]\n    int[] faceVertexIndices = [0, 1, 2]\n")
CASES["usda syntax error"] = lambda root: _one_file(root, "bad.usda", b"#usda 1.0\ndef Mesh {{{{\n")
CASES["usda empty file"] = lambda root: _one_file(root, "bad.usda", b"")
CASES["usda non-UTF-8"] = lambda root: _one_file(root, "bad.usda", USDA_HEAD + b'    string s = "\xff\xfe"\n}\n')
CASES["usdc empty file"] = lambda root: _one_file(root, "bad.usdc", b"")
CASES["usdc binary garbage"] = lambda root: _one_file(root, "bad.usdc", b"PXR-USDC" + GARBAGE)
CASES["usdc truncated"] = lambda root: _one_file(
    root, "bad.usdc", (DATA / "blender-usd" / "anim.usdc").read_bytes()[:20000])
CASES["usdc truncated to its header"] = lambda root: _one_file(
    root, "bad.usdc", (DATA / "blender-usd" / "anim.usdc").read_bytes()[:88])


def _usdz(members: dict) -> bytes:
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w", zipfile.ZIP_STORED) as z:
        for name, data in members.items():
            z.writestr(name, data)
    return out.getvalue()


CASES["usdz empty zip"] = lambda root: _one_file(root, "bad.usdz", _usdz({}))
CASES["usdz binary garbage"] = lambda root: _one_file(root, "bad.usdz", GARBAGE)
CASES["usdz of a text file"] = lambda root: _one_file(root, "bad.usdz", _usdz({"readme.txt": b"hello"}))
CASES["usdz truncated"] = lambda root: _one_file(
    root, "bad.usdz", _usdz({"a.usdc": (DATA / "blender-usd" / "anim.usdc").read_bytes()})[:5000])
CASES["usdz of garbage usdc"] = lambda root: _one_file(root, "bad.usdz", _usdz({"a.usdc": b"PXR-USDC" + GARBAGE}))


# ------------------------------------------------------------------ PC2 / MDD
REST = DATA / "blender-cache" / "rest.obj"


def _pc2(n_points, n_samples, body=b"", start=1.0, rate=1.0, sig=b"POINTCACHE2\0") -> bytes:
    return struct.pack("<12siiffi", sig, 1, n_points, start, rate, n_samples) + body


def _rest(n_frames: int) -> bytes:
    """``n_frames`` blocks of the rest mesh's positions (float32), moving up a little per frame."""
    lines = [ln.split()[1:4] for ln in REST.read_text().splitlines() if ln.startswith("v ")]
    v = np.array(lines, dtype=np.float32)
    return np.stack([v + np.float32(0.01 * k) for k in range(n_frames)]).astype("<f4").tobytes()


def _cache(name, suffix, payload):
    CASES[name] = lambda root: _one_file(root, f"bad{suffix}", payload(), ["--topology", str(REST)])


_cache("pc2 2**31 points in 1 KB", ".pc2", lambda: _pc2(2**31 - 1, 2, bytes(1000)))
_cache("pc2 2**30 samples in 1 KB", ".pc2", lambda: _pc2(209, 2**30, bytes(1000)))
_cache("pc2 negative counts", ".pc2", lambda: _pc2(-209, -2, bytes(1000)))
_cache("pc2 empty file", ".pc2", lambda: b"")
_cache("pc2 header cut", ".pc2", lambda: _pc2(209, 2)[:20])
_cache("pc2 wrong signature", ".pc2", lambda: _pc2(209, 1, _rest(1), sig=b"POINTCACHE3\0"))
_cache("pc2 nan sample rate", ".pc2", lambda: _pc2(209, 2, _rest(2), rate=float("nan")))
_cache("pc2 inf start frame", ".pc2", lambda: _pc2(209, 2, _rest(2), start=float("inf")))
_cache("pc2 zero sample rate", ".pc2", lambda: _pc2(209, 2, _rest(2), rate=0.0))
_cache("pc2 points not the rest mesh's", ".pc2", lambda: _pc2(5, 2, bytes(2 * 5 * 12)))
_cache("pc2 inf positions", ".pc2", lambda: _pc2(209, 1, np.full(209 * 3, np.inf, "<f4").tobytes()))
_cache("pc2 binary garbage", ".pc2", lambda: GARBAGE)
_cache("mdd 2**31 points in 1 KB", ".mdd", lambda: struct.pack(">ii", 2, 2**31 - 1) + bytes(1000))
_cache("mdd 2**31 frames in 1 KB", ".mdd", lambda: struct.pack(">ii", 2**31 - 1, 209) + bytes(1000))
_cache("mdd negative counts", ".mdd", lambda: struct.pack(">ii", -1, -209) + bytes(1000))
_cache("mdd empty file", ".mdd", lambda: b"")
_cache("mdd header only", ".mdd", lambda: struct.pack(">ii", 2, 209))
_cache("mdd nan frame times", ".mdd", lambda: struct.pack(">ii", 2, 209) + np.full(2, np.nan, ">f4").tobytes()
       + np.frombuffer(_rest(2), "<f4").astype(">f4").tobytes())
_cache("mdd binary garbage", ".mdd", lambda: GARBAGE)
def _garbage_topology(root):
    _one_file(root, "t.obj", GARBAGE)
    arg, extra, _ = _one_file(root, "bad.pc2", _pc2(4, 1, bytes(48)), ["--topology", str(root / "t.obj")])
    return arg, extra, "t.obj"


CASES["pc2 topology mesh is garbage"] = _garbage_topology


# ------------------------------------------------------------------ the probe
def probe(names=None, root: Path | None = None) -> list[dict]:
    """Run every case through ``compress`` and ``validate`` of the CLI, each in a forked child: exit
    status, stderr lines, peak memory above the parent's (MB)."""
    import resource
    import sys
    import tempfile

    from meshlab_motion.cli import main

    base_rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    rows = []
    root = Path(root or tempfile.mkdtemp(prefix="bad-inputs-"))
    for k, name in enumerate(names or CASES):
        where = root / f"case{k:03d}"
        arg, extra, shown = CASES[name](where)
        for cmd in (["validate", arg, *extra], ["compress", arg, *extra, "-o", str(where / "out.mmc")]):
            err = where / "stderr"
            pid = os.fork()
            if pid == 0:  # pragma: no cover - the child
                fd = os.open(err, os.O_WRONLY | os.O_CREAT | os.O_TRUNC)
                os.dup2(fd, 2)
                os.dup2(os.open(os.devnull, os.O_WRONLY), 1)
                try:
                    code = main(cmd)
                except SystemExit as exc:
                    code = exc.code if isinstance(exc.code, int) else 1
                except BaseException:  # noqa: BLE001
                    import traceback

                    traceback.print_exc()
                    code = 1
                sys.stderr.flush()
                os._exit(code)
            _, status, usage = os.wait4(pid, 0)
            lines = err.read_text(errors="replace").splitlines()
            rows.append({
                "case": name, "command": cmd[0], "shown": shown,
                "status": os.WEXITSTATUS(status) if os.WIFEXITED(status) else -os.WTERMSIG(status),
                "stderr": lines, "peak_mb": round(usage.ru_maxrss / 1024 - base_rss, 1),
            })
    return rows


def verdict(row: dict) -> str:
    """"ok" (exit 0, or exit 2 with one line naming the file), else what is wrong."""
    if row["status"] == 0:
        return "ok"
    if row["status"] != 2:
        return f"exit {row['status']}"
    errors = [ln for ln in row["stderr"] if ln.startswith("meshlab-motion: error: ")]
    if len(row["stderr"]) != 1 or len(errors) != 1:
        return f"{len(row['stderr'])} stderr lines"
    shown = row["shown"].encode("utf-8", "backslashreplace").decode() if row["shown"] else ""
    text = errors[0].encode("utf-8", "surrogateescape").decode("utf-8", "replace")
    stem = row["shown"].rsplit(".", 1)[0] + "."  # one-file readers name frames <stem>.<frame>.obj
    if not any(s in text for s in (row["shown"], shown, ascii(row["shown"])[1:-1], stem)):
        return "does not name the file"
    return "ok"


if __name__ == "__main__":  # pragma: no cover
    import sys

    rows = probe(sys.argv[1:] or None)
    for row in rows:
        v = verdict(row)
        if v != "ok" or row["peak_mb"] > 256:
            print(f"{row['case']!r:45} {row['command']:9} {v:24} {row['peak_mb']:7.1f} MB  "
                  f"{' | '.join(row['stderr'])[:300]}")
    bad = sum(verdict(r) != "ok" or r["peak_mb"] > 256 for r in rows)
    print(f"{len(CASES)} cases, {len(rows)} runs, {bad} not one line / exit 2 / bounded memory")
