"""Wavefront OBJ frames: the numpy reader and the writer.

Reading (:func:`read_obj_frame`)
    ``v x y z [r g b [a]]``, ``vt u [v [w]]``, ``vn x y z`` and ``f`` lines with polygons of any size, each
    corner ``a``, ``a/b``, ``a//c`` or ``a/b/c`` (1-based or negative = relative indices); ``o``, ``g``,
    ``s``, ``usemtl`` statements with the number of faces before them; ``mtllib`` names, whose files are
    read from beside the frame. CRLF line ends, ``\\`` line continuations, tabs, indented lines and ``#``
    comments (whole-line and trailing) are accepted. Other statements are ignored and counted by
    keyword; those that describe geometry a polygon mesh cannot hold (``l``, ``p``, free-form curves and
    surfaces, ``call``) are counted apart so the loader names them in one warning.

    Speed: the face lines are grouped by corner count and every group is parsed with one
    ``np.fromstring`` call (no Python loop per face in the common case of one index form per file).
    Given the previous frame's result (``ref``), a frame whose face lines and other non-``v`` lines are
    byte-identical to it reuses its polygons and attributes and parses only its ``v`` lines.

Writing (:func:`write_sequence`)
    Every frame gets its ``mtllib`` lines, the ``o``/``g``/``s``/``usemtl`` statements back at their face
    positions, ``v`` (with colours), ``vt``, ``vn`` and ``f`` lines with the input's polygon sizes, corner
    order and index forms; the ``.mtl`` files are written beside the frames. Only the ``v`` (and, for
    moved positions, ``vn``) lines change from frame to frame; everything else is formatted once.
"""

from __future__ import annotations

import dataclasses
import os
import re
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import DroppedDataWarning, ParameterError, SequenceError
from ..sequence import Surface, frame_normals, triangle_surface, validate_arrays
from .atomic import AtomicFiles, atomic_write_bytes
from .frame import Format, FrameMesh
from .frame import where as _where
from .numtext import g17_rows
from .onefile import srgb_colors
from .outputs import check_outputs

__all__ = ["obj_file_names", "read_obj_frame", "write_obj", "write_obj_sequence", "write_sequence"]

_VF = (b"v ", b"f ")
#: Statements kept with their face positions (``mtllib`` is kept per frame, apart).
STATE_KEYWORDS = ("o", "g", "s", "usemtl")
#: Statements that describe geometry a polygon mesh cannot hold: dropped, with one warning.
GEOMETRY_KEYWORDS = frozenset(
    "l p curv curv2 surf cstype deg bmat step parm trim hole scrv sp end con vp fo call".split()
)
_ABSENT = np.int64(-(2**62))  # an index field a corner does not have (``a//c`` has no texture index)
_CONT = re.compile(rb"\\[ \t]*\r?\n")
_TWO_SLASHES = re.compile(rb"/[^\s/]*/")
_THREE_SLASHES = re.compile(rb"/[^\s/]*/[^\s/]*/")
# corner forms: (has texture index, has normal index) -> token
_FORMS = {(False, False): "%d", (True, False): "%d/%d", (False, True): "%d//%d", (True, True): "%d/%d/%d"}


def _fromstring(text: bytes, dtype) -> np.ndarray | None:
    """``np.fromstring(text, sep=" ")``, ``None`` when it cannot be read to its end."""
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecationWarning)  # unmatched data -> an error, not a warning
        try:
            return np.fromstring(text, sep=" ", dtype=dtype)
        except (ValueError, DeprecationWarning):
            return None


def _shown(line: bytes) -> str:
    return repr(line[:60].decode(errors="replace"))


# --------------------------------------------------------------------------------------------------
# reading
# --------------------------------------------------------------------------------------------------
_KIND = {b"v ": 1, b"f ": 2, b"vt": 3, b"vn": 4}  # by the first two bytes of a line


class _Lines:
    """The lines of a file and what kind each one is: 1 ``v``, 2 ``f``, 3 ``vt``, 4 ``vn``, 0 anything
    else (one classification pass; selections through an object array, no Python loop per line)."""

    def __init__(self, data: bytes):
        if b"\\" in data and (b"\\\n" in data or b"\\\r" in data):
            data = _CONT.sub(b" ", data)
        lines = data.splitlines()
        self.trailing_comments = False
        if b"\t" not in data and self._classify_bytes(data, lines):
            return
        if b"\t" in data or data[:1] == b" ":
            lines = [ln.replace(b"\t", b" ").strip() for ln in lines]
        self._classify(lines)
        if any(ln[:1] == b" " for ln in self.select(0)):  # indented lines somewhere: strip them all
            self._classify([ln.strip() for ln in lines])
        for k, head in ((3, b"\nvt "), (4, b"\nvn ")):  # 'vt'/'vn' must be followed by a space
            sel = self.select(k)
            if sel and (b"\n".join(sel).count(head) != len(sel) - 1 or sel[0][2:3] != b" "):
                bad = np.flatnonzero(self.kind == k)[[ln[2:3] != b" " for ln in sel]]
                self.kind[bad] = 0
        hashes = data.count(b"#")
        self.trailing_comments = hashes > sum(1 for ln in self.select(0) if ln[:1] == b"#")

    def _classify(self, lines: list[bytes]) -> None:
        self.lines = lines
        self.array = np.array(lines, dtype=object) if lines else np.zeros(0, dtype=object)
        heads = [ln[:2] for ln in lines]
        self.kind = np.fromiter(map(_KIND.get, heads, [0] * len(heads)), dtype=np.int8, count=len(heads))

    def _classify_bytes(self, data: bytes, lines: list[bytes]) -> bool:
        """Classify from the first bytes of every line, vectorized (``False``: lines are not the
        ``\\n``-separated ones, or some are indented; the caller classifies line by line)."""
        a = np.frombuffer(data, dtype=np.uint8)
        starts = np.concatenate([[0], np.flatnonzero(a == 10) + 1])
        starts = starts[starts < a.size]
        if starts.size != len(lines) or a.size == 0:  # bare CR line ends
            return False
        last = a.size - 1
        c0, c1, c2 = a[starts], a[np.minimum(starts + 1, last)], a[np.minimum(starts + 2, last)]
        if (c0 == 32).any():
            return False
        v = c0 == ord("v")
        kind = np.zeros(starts.size, dtype=np.int8)
        kind[v & (c1 == 32)] = 1
        kind[(c0 == ord("f")) & (c1 == 32)] = 2
        kind[v & (c1 == ord("t")) & (c2 == 32)] = 3
        kind[v & (c1 == ord("n")) & (c2 == 32)] = 4
        self.lines = lines
        self.array = np.array(lines, dtype=object)
        self.kind = kind
        self.trailing_comments = data.count(b"#") > int((c0 == ord("#")).sum())
        return True

    def select(self, kind: int) -> list[bytes]:
        return self.array[self.kind == kind].tolist()

    def line_of(self, kind: int, i: int) -> int:
        """1-based line number of the ``i``-th (0-based) line of ``kind``."""
        return int(np.flatnonzero(self.kind == kind)[i]) + 1

    def before(self, kind: int, at: np.ndarray) -> np.ndarray:
        """How many lines of ``kind`` precede each line index ``at``."""
        return np.cumsum(self.kind == kind)[at] - (self.kind[at] == kind)

    def defined_before_faces(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per ``f`` line: how many ``v``, ``vt``, ``vn`` lines precede it (for relative indices)."""
        fpos = np.flatnonzero(self.kind == 2)
        return tuple(self.before(c, fpos) for c in (1, 3, 4))


def _strip_comments(lines: list[bytes]) -> list[bytes]:
    return [ln.split(b"#", 1)[0].rstrip() if b"#" in ln else ln for ln in lines]


def _token_counts(lines: list[bytes], skip: int, n_lines: int | None = None) -> np.ndarray:
    """Whitespace-separated tokens per line after the first ``skip`` bytes (vectorized over the bytes);
    ``n_lines``: ``lines`` is one text of that many ``\\n``-separated lines."""
    text = b"\n".join([ln[skip:] for ln in lines]) if skip else b"\n".join(lines)
    if n_lines is None:
        n_lines = len(lines)
    a = np.frombuffer(text, dtype=np.uint8)
    if a.size == 0:
        return np.zeros(n_lines, dtype=np.int64)
    space = a <= 32
    starts = np.flatnonzero(~space[1:] & space[:-1]) + 1
    if not space[0]:
        starts = np.r_[0, starts]
    line = np.searchsorted(np.flatnonzero(a == 10), starts)
    return np.bincount(line, minlength=n_lines)


def _slow_rows(lines: list[bytes], width: tuple[int, int], what: str, where: str, line_of) -> np.ndarray:
    """Parse ``v``/``vt``/``vn`` lines one by one into ``(n, width[1])`` (missing values: ``nan``)."""
    lo, hi = width
    out = np.full((len(lines), hi), np.nan)
    for i, line in enumerate(lines):
        toks = line.split()[1:]
        if not lo <= len(toks) <= hi:
            raise SequenceError(
                f"{where}: {what} {i + 1} (line {line_of(i)}) has {len(toks)} values: {_shown(line)}"
            )
        try:
            out[i, : len(toks)] = [float(t) for t in toks]
        except ValueError:
            raise SequenceError(
                f"{where}: cannot parse {what} {i + 1} (line {line_of(i)}): {_shown(line)}"
            ) from None
    return out


def _rows(lines, skip: int, width: tuple[int, int], what: str, where: str, line_of) -> np.ndarray:
    """The values of ``v``/``vt``/``vn`` lines as ``(n, k)`` float64: one ``np.fromstring`` call when every
    line has the same number ``k`` of values, else line by line (``nan`` for missing values)."""
    if not lines:
        return np.zeros((0, width[1]))
    n = len(lines)
    ntok = _token_counts(lines, skip)
    k = int(ntok[0])
    if width[0] <= k <= width[1] and (ntok == k).all():
        flat = _fromstring(b"\n".join([ln[skip:] for ln in lines]), np.float64)
        if flat is not None and flat.size == n * k:
            return flat.reshape(n, k)
    return _slow_rows(lines, width, what, where, line_of)


def _face_fields(text: bytes, k: int, n_lines: int) -> tuple[int, tuple[bool, bool]] | None:
    """Which index form every corner of these ``n_lines`` ``k``-corner face lines uses, from slash counts:
    ``(fields per corner, (has texture index, has normal index))``; ``None`` when forms are mixed."""
    corners = k * n_lines
    slashes = text.count(b"/")
    if slashes == 0:
        return 1, (False, False)
    if slashes == corners and not _TWO_SLASHES.search(text):
        return 2, (True, False)
    if slashes == 2 * corners and not _THREE_SLASHES.search(text):
        doubles = text.count(b"//")
        if doubles == corners:
            return 2, (False, True)
        if doubles == 0:
            return 3, (True, True)
    return None


def _slow_faces(lines: list[bytes], where: str, face_no, line_of) -> np.ndarray:
    """Face lines of one corner count, one by one: ``(n, k, 3)`` int64, ``_ABSENT`` for missing fields."""
    k = len(lines[0].split()) - 1
    out = np.full((len(lines), k, 3), _ABSENT, dtype=np.int64)
    for i, line in enumerate(lines):
        toks = line.split()[1:]
        forms = set()
        for j, tok in enumerate(toks):
            parts = tok.split(b"/")
            if len(parts) > 3 or not parts[0]:
                raise SequenceError(
                    f"{where}: cannot parse face {face_no(i)} (line {line_of(i)}): {_shown(line)}"
                )
            forms.add(tuple(bool(p) for p in parts[1:]) + (False,) * (3 - len(parts)))
            try:
                out[i, j, : len(parts)] = [int(p) if p else _ABSENT for p in parts]
            except (ValueError, OverflowError):  # OverflowError: an index of more than 63 bits
                raise SequenceError(
                    f"{where}: cannot parse face {face_no(i)} (line {line_of(i)}): {_shown(line)}"
                ) from None
        if len(forms) > 1:
            raise SequenceError(
                f"{where}: face {face_no(i)} (line {line_of(i)}) mixes corner forms (a, a/b, a//c, a/b/c): "
                f"{_shown(line)}"
            )
    return out


def _parse_faces(flines: list[bytes], where: str, info: _Lines, counts: tuple[int, int, int]):
    """Polygons of the ``f`` lines: ``(sizes (P,), v (C,), vt (C,) or None, vn (C,) or None)``, 0-based.

    Lines are grouped by corner count; each group is parsed with one ``np.fromstring`` call when all its
    corners use one form (``a``, ``a/b``, ``a//c``, ``a/b/c``), line by line otherwise. ``counts`` are the
    numbers of ``v``, ``vt``, ``vn`` lines of the file (for range checks).
    """

    def line_of_face(i):
        return info.line_of(2, i)

    sizes = _token_counts(flines, 2)
    short = np.flatnonzero(sizes < 3)
    if short.size:
        i = int(short[0])
        raise SequenceError(
            f"{where}: face {i + 1} (line {line_of_face(i)}) has only {int(sizes[i])} vertices"
        )
    start = np.cumsum(sizes) - sizes
    fields = np.full((int(sizes.sum()), 3), _ABSENT, dtype=np.int64)
    ks = np.unique(sizes)
    for k in ks.tolist():  # one pass per distinct corner count (a handful)
        idx = np.arange(sizes.size) if ks.size == 1 else np.flatnonzero(sizes == k)
        group = flines if ks.size == 1 else [flines[i] for i in idx.tolist()]
        text = b"\n".join([ln[2:] for ln in group])
        form = _face_fields(text, k, len(group))
        arr = None
        if form is not None:
            nf, (has_t, has_n) = form
            flat = _fromstring(text.replace(b"//", b" ").replace(b"/", b" ") if nf > 1 else text, np.int64)
            if flat is not None and flat.size == len(group) * k * nf:
                flat = flat.reshape(len(group), k, nf)
                arr = np.full((len(group), k, 3), _ABSENT, dtype=np.int64)
                arr[:, :, 0] = flat[:, :, 0]
                if has_t:
                    arr[:, :, 1] = flat[:, :, 1]
                if has_n:
                    arr[:, :, 2] = flat[:, :, nf - 1]
        if arr is None:
            arr = _slow_faces(
                group, where, lambda i, idx=idx: int(idx[i]) + 1, lambda i, idx=idx: line_of_face(int(idx[i]))
            )
        pos = (start[idx][:, None] + np.arange(k)).ravel()
        fields[pos] = arr.reshape(-1, 3)
    face_of_corner = np.repeat(np.arange(sizes.size), sizes)
    before = None
    out = []
    for col, (what, n) in enumerate(zip(("vertex", "texture coordinate", "normal"), counts, strict=True)):
        raw = fields[:, col]
        present = raw != _ABSENT
        if col and not present.any():
            out.append(None)
            continue
        zero = present & (raw == 0)
        if zero.any():
            i = int(face_of_corner[np.flatnonzero(zero)[0]])
            raise SequenceError(
                f"{where}: face {i + 1} (line {line_of_face(i)}) uses {what} index 0 (OBJ indices start at 1)"
            )
        idx = np.where(present, raw - 1, -1)
        neg = present & (raw < 0)
        if neg.any():  # relative index -j: the j-th such element defined before this face line
            if before is None:
                before = info.defined_before_faces()
            idx = np.where(neg, before[col][face_of_corner] + raw, idx)
        bad = present & ((idx < 0) | (idx >= n))
        if bad.any():
            c = int(np.flatnonzero(bad)[0])
            i = int(face_of_corner[c])
            plural = "vertices" if col == 0 else f"{what}s"
            raise SequenceError(
                f"{where}: face {i + 1} (line {line_of_face(i)}) refers to {what} {int(idx[c]) + 1} "
                f"but the file has {n} {plural}"
            )
        out.append(idx)
    return sizes, out[0], out[1], out[2]


def _mtl_names(rest: str, folder: Path) -> tuple[str, ...]:
    """The library names of an ``mtllib`` line: the whole rest if that file exists (a name with spaces),
    else its whitespace-separated names."""
    if not rest:
        return ()
    if " " in rest and (folder / rest).is_file():
        return (rest,)
    return tuple(rest.split())


@dataclass(eq=False)
class _ObjKey:
    """What the next frame's reader compares against (byte-identical parts are not parsed again)."""

    face_text: bytes
    other_lines: list
    other_pos: list
    vt_text: bytes
    vn_text: bytes
    statements: tuple
    relative: bool
    # the bytes before and after the ``v`` lines when they are one block of ``n_v`` lines of ``v_width``
    # values (plain ``\n`` lines, no comments): a frame with the same bytes around its ``v`` block is
    # read from that block alone (``_same_but_vertices``)
    head: bytes | None = None
    tail: bytes | None = None
    n_v: int = 0
    v_width: int = 0


def _vertex_block(data: bytes, info, vwidth: int) -> tuple[bytes, bytes] | None:
    """``(head, tail)``: the bytes around the ``v`` lines of ``data`` when they are one block of plain
    lines (None otherwise)."""
    vpos = np.flatnonzero(info.kind == 1)
    if (
        vwidth == 0
        or info.trailing_comments
        or vpos.size == 0
        or vpos[-1] - vpos[0] + 1 != vpos.size
        or any(c in data for c in (b"\r", b"\t", b"\\"))
    ):
        return None
    lines = info.lines
    a, b = int(vpos[0]), int(vpos[-1])
    head = b"".join(ln + b"\n" for ln in lines[:a])
    end = b"\n" if data.endswith(b"\n") else b""
    tail = b"\n" + b"\n".join(lines[b + 1 :]) + end if b + 1 < len(lines) else end
    body = len(data) - len(head) - len(tail)
    if body <= 0 or not (data.startswith(head) and data.endswith(tail)):
        return None
    return head, tail


def _same_but_vertices(data: bytes, ref: FrameMesh, key: _ObjKey):
    """The frame when ``data`` is ``key.head + v lines + key.tail`` with ``key.n_v`` lines of
    ``key.v_width`` values each (the other lines byte-identical to the reference's), else None."""
    h, t = key.head, key.tail
    if len(data) <= len(h) + len(t) or not (data.startswith(h) and data.endswith(t)):
        return None
    block = data[len(h) : len(data) - len(t)]
    n = key.n_v
    if (
        not block.startswith(b"v ")
        or block.count(b"\n") != n - 1
        or block.count(b"v ") != n  # every "v " starts a line
        or block.count(b"\nv ") != n - 1
        or any(c in block for c in (b"#", b"\r", b"\t", b"\\"))
    ):
        return None
    ntok = _token_counts([block], 0, n_lines=n)
    if not (ntok == key.v_width + 1).all():
        return None
    flat = _fromstring(block.replace(b"v ", b"  "), np.float64)
    if flat is None or flat.size != n * key.v_width:
        return None
    notes: list[str] = []
    lost: list[str] = []
    vertices, colors = _split_vertex_rows(flat.reshape(n, key.v_width), notes, lost)
    return FrameMesh(
        vertices=vertices, face_sizes=ref.face_sizes, face_corners=ref.face_corners,
        uv=ref.uv, uv_index=ref.uv_index, normals=ref.normals, normal_index=ref.normal_index,
        n_normals=ref.n_normals, colors=colors, statements=ref.statements, mtllib=ref.mtllib,
        materials=ref.materials, missing_mtl=ref.missing_mtl, unknown=dict(ref.unknown),
        dropped=dict(ref.dropped), notes=notes, lost=lost, same={"faces", "uv", "normals", "statements"},
        extras=ref.extras, key=key,
    )


def read_obj_frame(
    path, frame: int | None = None, ref: FrameMesh | None = None, *, all_normals: bool = False
) -> FrameMesh:
    """Read one OBJ frame file.

    Parameters
    ----------
    path : str or PathLike
    frame : int, optional
        1-based frame number, used in messages.
    ref : FrameMesh, optional
        An earlier frame of the same sequence read by this function: parts byte-identical to its parts
        are taken from it instead of being parsed again (and listed in the result's ``same``). Normals
        that differ from ``ref``'s are then not parsed (``normals`` is ``None``; they move with the mesh)
        unless ``all_normals`` asks for them (custom normals: the loader keeps every frame's values).

    Returns
    -------
    FrameMesh
        Positions, polygons (0-based), ``vt``/``vn`` with per-corner indices (``-1``: none), colours,
        statements with face positions, ``mtllib`` names and the ``.mtl`` files found beside the frame,
        counts of ignored and dropped statements. ``extras["obj"]["statement_counts"]`` holds, per
        statement, how many ``v``/``vt``/``vn`` lines precede it, so a writer keeps the blocks in order.

    Raises ``SequenceError`` naming the file (and frame), the face or line, and what is wrong.
    """
    path = Path(path)
    where = _where(path, frame)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise SequenceError(f"{where}: cannot read file: {exc.strerror or exc}") from None
    if not data.strip():
        raise SequenceError(f"{where}: empty file")
    if b"\0" in data[:4096]:
        raise SequenceError(f"{where}: not a text OBJ file (binary data)")
    if ref is not None and isinstance(ref.key, _ObjKey) and ref.key.head is not None:
        fast = _same_but_vertices(data, ref, ref.key)
        if fast is not None:
            return fast
    info = _Lines(data)
    vlines, flines = info.select(1), info.select(2)
    other_pos = np.flatnonzero((info.kind != 1) & (info.kind != 2))  # vt, vn, statements, comments, ...
    other_raw = info.array[other_pos].tolist()
    comments = info.trailing_comments  # '#' anywhere but at the start of a line
    if comments:
        vlines, flines = _strip_comments(vlines), _strip_comments(flines)
    if not vlines:
        raise SequenceError(f"{where}: no vertices ('v' lines) in the file")
    if not flines:
        raise SequenceError(f"{where}: no faces ('f' lines) in the file")

    vrows = _rows(vlines, 2, (3, 7), "vertex", where, lambda i: info.line_of(1, i))
    notes: list[str] = []
    lost: list[str] = []
    vertices, colors = _split_vertex_rows(vrows, notes, lost)
    key = ref.key if ref is not None and isinstance(ref.key, _ObjKey) else None
    face_text = b"\n".join(flines)
    same: set[str] = set()
    if key is not None and not key.relative and face_text == key.face_text:
        same.add("faces")
        if other_raw == key.other_lines and np.array_equal(other_pos, key.other_pos):
            # everything but the v lines is byte-identical to the reference frame
            same.update(("uv", "normals", "statements"))
            return FrameMesh(
                vertices=vertices, face_sizes=ref.face_sizes, face_corners=ref.face_corners,
                uv=ref.uv, uv_index=ref.uv_index, normals=ref.normals, normal_index=ref.normal_index,
                n_normals=ref.n_normals, colors=colors, statements=ref.statements, mtllib=ref.mtllib,
                materials=ref.materials, missing_mtl=ref.missing_mtl, unknown=dict(ref.unknown),
                dropped=dict(ref.dropped), notes=notes, lost=lost, same=same, extras=ref.extras, key=key,
            )

    # the other lines: vt, vn, statements, comments, unknown
    vt_lines, vn_lines = info.select(3), info.select(4)
    if comments:
        vt_lines, vn_lines = _strip_comments(vt_lines), _strip_comments(vn_lines)
    misc_pos = np.flatnonzero(info.kind == 0)
    misc_raw = info.array[misc_pos].tolist()
    misc = [
        (j, ln)
        for j, ln in zip(misc_pos.tolist(), _strip_comments(misc_raw) if comments else misc_raw, strict=True)
        if ln and ln[:1] != b"#"
    ]
    statements, stmt_pos, mtllib, unknown, dropped = [], [], [], {}, {}
    for j, ln in misc:  # statements and unknown lines: few
        parts = ln.split(None, 1)
        kw = parts[0].decode("utf-8", errors="replace")
        text = parts[1].strip().decode("utf-8", errors="replace") if len(parts) > 1 else ""
        if kw in STATE_KEYWORDS:
            statements.append((kw, text))
            stmt_pos.append(j)
        elif kw == "mtllib":
            mtllib.extend(_mtl_names(text, path.parent))
        elif kw in ("v", "vt", "vn", "f"):
            raise SequenceError(f"{where}: '{kw}' line without values (line {j + 1})")
        elif kw in GEOMETRY_KEYWORDS:
            dropped[kw] = dropped.get(kw, 0) + 1
        else:
            unknown[kw] = unknown.get(kw, 0) + 1
    if statements:
        fb = info.before(2, np.asarray(stmt_pos, dtype=np.int64))  # faces before each statement
        statements = tuple((int(n), kw, text) for n, (kw, text) in zip(fb.tolist(), statements, strict=True))
    else:
        statements = ()
    if key is not None and statements == key.statements:
        same.add("statements")

    vt_text, vn_text = b"\n".join(vt_lines), b"\n".join(vn_lines)
    uv = None
    if key is not None and vt_text == key.vt_text:
        uv = ref.uv
        same.add("uv")
    elif vt_lines:
        t = _rows(vt_lines, 3, (1, 3), "texture coordinate", where, lambda i: info.line_of(3, i))
        t = np.nan_to_num(t, nan=0.0)  # 'vt u' means v = 0
        if t.shape[1] == 3 and (t[:, 2] != 0).any():
            lost.append("the third texture coordinate (w of 'vt u v w')")
        uv = np.ascontiguousarray(t[:, :2]) if t.shape[1] >= 2 else np.concatenate([t, 0 * t], axis=1)
    normals = None
    if key is not None and vn_text == key.vn_text:
        normals = ref.normals
        same.add("normals")
    elif (key is None or all_normals) and vn_lines:
        normals = _rows(vn_lines, 3, (3, 3), "normal", where, lambda i: info.line_of(4, i))
    # (a later frame whose normals differ: not parsed, they move with the mesh; frame 1's are kept)

    if "faces" in same:
        sizes, corners = ref.face_sizes, ref.face_corners
        uv_index, normal_index = ref.uv_index, ref.normal_index
    else:
        sizes, corners, uv_index, normal_index = _parse_faces(
            flines, where, info, (len(vlines), len(vt_lines), len(vn_lines))
        )
    if uv is not None and uv_index is None:
        uv_index = np.full(corners.size, -1, dtype=np.int64)
    if vn_lines and normal_index is None:
        normal_index = np.full(corners.size, -1, dtype=np.int64)

    if key is not None and tuple(mtllib) == ref.mtllib:
        materials, missing = ref.materials, list(ref.missing_mtl)
    else:
        materials, missing = {}, []
        for name in mtllib:
            try:
                materials[name] = (path.parent / name).read_bytes()
            except OSError:
                missing.append(name)
    if key is not None and "statements" in same:
        extras = ref.extras
    else:
        obj_layout = {}
        if statements:
            at = np.asarray(stmt_pos, dtype=np.int64)
            counts = np.stack([info.before(c, at) for c in (1, 3, 4)], axis=1)
            obj_layout["statement_counts"] = counts.tolist()
        decimals = _fixed_decimals(vn_text) if key is None and vn_lines else None
        if decimals is not None:
            obj_layout["vn_decimals"] = decimals
        extras = {"obj": obj_layout} if obj_layout else {}
    new_key = _ObjKey(face_text, other_raw, other_pos, vt_text, vn_text, statements, b"-" in face_text)
    block = _vertex_block(data, info, vrows.shape[1] if not np.isnan(vrows).any() else 0)
    if block is not None and not new_key.relative:
        new_key.head, new_key.tail = block
        new_key.n_v, new_key.v_width = len(vlines), int(vrows.shape[1])
    return FrameMesh(
        vertices=vertices, face_sizes=sizes, face_corners=corners, uv=uv, uv_index=uv_index,
        normals=normals, normal_index=normal_index, n_normals=len(vn_lines), colors=colors,
        statements=statements, mtllib=tuple(mtllib), materials=materials, missing_mtl=tuple(missing),
        unknown=unknown, dropped=dropped, notes=notes, lost=lost, same=same, extras=extras, key=new_key,
    )


def _fixed_decimals(text: bytes) -> int | None:
    """The number of decimals (4 or more) when every value of these ``vn`` lines is printed with that many
    (Blender writes ``%.4f``), else ``None``."""
    toks = text.split()
    values = [t for t in toks if t != b"vn"]
    if not values or b"." not in values[0] or b"e" in text or b"E" in text:
        return None
    d = len(values[0]) - values[0].index(b".") - 1
    if d >= 4 and all(len(t) - t.find(b".") - 1 == d and b"." in t for t in values):
        return d
    return None


def _split_vertex_rows(rows: np.ndarray, notes: list, lost: list) -> tuple[np.ndarray, np.ndarray | None]:
    """``v`` values -> positions ``(N, 3)`` and colours ``(N, 3|4)`` in [0, 1] (or None)."""
    xyz = np.ascontiguousarray(rows[:, :3])
    width = rows.shape[1]
    if width == 3:
        return xyz, None
    extra = rows[:, 3:]
    have = ~np.isnan(extra)
    if width == 4:  # v x y z w: a rational weight, meaningless for polygons
        if have.any() and (extra[have] != 1).any():
            lost.append("vertex weights (w of 'v x y z w')")
        return xyz, None
    n_have = have.sum(axis=1)
    if not (n_have == n_have[0]).all() or n_have[0] not in (3, 4):
        lost.append("vertex colours given for only some vertices")
        return xyz, None
    c = extra[:, : int(n_have[0])]
    if not np.isfinite(c).all() or c.min() < 0:
        lost.append("vertex colours outside [0, 1]")
        return xyz, None
    if c.max() > 1:
        if c.max() > 255:
            lost.append("vertex colours outside [0, 255]")
            return xyz, None
        c = c / 255.0
        notes.append("vertex colours in 0..255 were scaled to [0, 1]")
    return xyz, np.ascontiguousarray(c)


# --------------------------------------------------------------------------------------------------
# writing
# --------------------------------------------------------------------------------------------------
def obj_file_names(names) -> list[str]:
    """The OBJ file name of every frame name (``.off``/``.ply`` become ``.obj``); checked plain and unique."""
    finals = []
    for n in (str(n) for n in names):
        if not n or os.path.basename(n) != n or n in (".", "..") or "\0" in n:
            raise ParameterError(f"frame name {n!r} must be a plain file name")
        p = Path(n)
        finals.append(p.name if p.suffix.lower() == ".obj" else p.stem + ".obj")
    if len(set(finals)) != len(finals):
        raise ParameterError("frame names must be unique")
    return finals


def _digits_exact(values: np.ndarray) -> int:
    """The fewest significant digits (6..17) with which ``%g`` text reads back to exactly ``values``."""
    flat = np.asarray(values, dtype=np.float64).ravel()
    if flat.size == 0:
        return 6
    items = tuple(flat.tolist())
    for p in (6, 7, 8, 9, 10, 12, 15, 17):
        back = np.fromstring((f"%.{p}g " * flat.size) % items, sep=" ")
        if np.array_equal(back, flat):
            return p
    return 17  # pragma: no cover - 17 digits always round-trip a float64


def _rows_text(prefix: str, values: np.ndarray, digits: int) -> list[str]:
    """One line ``prefix x y ...`` per row of ``values (n, k)``."""
    n, k = values.shape
    if n == 0:
        return []
    fmt = prefix + " " + " ".join([f"%.{digits}g"] * k) + "\n"
    return ((fmt * n) % tuple(values.ravel().tolist())).splitlines(keepends=True)


def _corner_form(index: np.ndarray | None, start: np.ndarray, what: str) -> np.ndarray:
    """Per polygon, whether its corners carry ``what`` indices (all or none: one OBJ form per face)."""
    if index is None:
        return np.zeros(start.size, dtype=bool)
    has = index >= 0
    some, every = np.logical_or.reduceat(has, start), np.logical_and.reduceat(has, start)
    partial = np.flatnonzero(some != every)
    if partial.size:
        raise ParameterError(f"polygon {int(partial[0]) + 1} has {what} indices on some corners only")
    return some


def _face_lines(surface: Surface) -> list[str]:
    """The ``f`` line of every polygon (input sizes, corner order and index forms), in face order."""
    sizes = surface.face_sizes
    start = np.cumsum(sizes) - sizes
    has_t = _corner_form(surface.uv_index, start, "texture")
    has_n = _corner_form(surface.normal_index, start, "normal")
    cols = [surface.face_corners + 1]
    cols.append(surface.uv_index + 1 if surface.uv_index is not None else None)
    cols.append(surface.normal_index + 1 if surface.normal_index is not None else None)
    out = np.empty(sizes.size, dtype=object)
    group = sizes * 4 + has_t * 2 + has_n
    for g in np.unique(group).tolist():  # one format string per (size, form): a handful
        k, ft, fn = g // 4, bool(g & 2), bool(g & 1)
        idx = np.flatnonzero(group == g)
        pos = (start[idx][:, None] + np.arange(k)).ravel()
        vals = np.stack([c[pos] for c, use in zip(cols, (True, ft, fn), strict=True) if use], axis=1)
        fmt = "f " + " ".join([_FORMS[(ft, fn)]] * k) + "\n"
        out[idx] = ((fmt * idx.size) % tuple(vals.ravel().tolist())).splitlines(keepends=True)
    return out.tolist()


class _ObjLayout:
    """The parts of an OBJ frame that are the same in every frame, formatted once.

    Blocks are emitted in the input's order: for every statement, the ``v``, ``vt``, ``vn`` and ``f``
    lines that came before it in the input (``extras["obj"]["statement_counts"]`` and the statements'
    face positions), then the statement; then what remains.
    """

    def __init__(self, surface: Surface, n_vertices: int, *, precision: int | None, static_normals: bool):
        self.surface = surface
        self.n = n_vertices
        self.vdigits = 17 if precision is None else int(precision)
        self.short_digits = None  # see frame_bytes
        decimals = surface.extras.get("obj", {}).get("vn_decimals") if surface.extras else None
        if precision is not None:
            self.nfmt = "vn " + " ".join([f"%.{int(precision)}g"] * 3) + "\n"
        elif decimals is not None:  # recomputed normals printed like the input's (Blender: 4 decimals)
            self.nfmt = "vn " + " ".join([f"%.{int(decimals)}f"] * 3) + "\n"
        else:
            self.nfmt = "vn %.8g %.8g %.8g\n"
        P = surface.n_polygons
        T = 0 if surface.uv is None else surface.uv.shape[0]
        Q = 0 if surface.normals is None else surface.normals.shape[0]
        st = surface.statements
        counts = surface.extras.get("obj", {}).get("statement_counts") if surface.extras else None
        if counts is None or len(counts) != len(st):
            counts = [[n_vertices, T, Q]] * len(st)
        ends = np.array([[min(c[0], n_vertices), min(c[1], T), min(c[2], Q), min(s[0], P)]
                         for c, s in zip(counts, st, strict=True)] + [[n_vertices, T, Q, P]], dtype=np.int64)
        ends = np.maximum.accumulate(ends, axis=0)  # block boundaries, never going back
        # no forward references: every v/vt/vn a segment's faces use is written before them
        start = np.cumsum(surface.face_sizes) - surface.face_sizes
        seg = np.searchsorted(ends[:, 3], np.arange(P), side="right")  # segment of every polygon
        for col, index in enumerate((surface.face_corners, surface.uv_index, surface.normal_index)):
            if index is None or P == 0:
                continue
            need = np.zeros(ends.shape[0], dtype=np.int64)
            np.maximum.at(need, seg, np.maximum.reduceat(index, start) + 1)
            ends[:, col] = np.maximum(ends[:, col], np.maximum.accumulate(need))
        self.ends = ends
        self.statement_lines = [f"{kw} {rest}\n" if rest else f"{kw}\n" for _, kw, rest in st]
        faces = _face_lines(surface)
        uv = [] if surface.uv is None else _rows_text("vt", surface.uv, _digits_exact(surface.uv))
        nrm = []
        if surface.normals is not None and static_normals:
            nrm = _rows_text("vn", surface.normals, _digits_exact(surface.normals))
        self.colors = surface.colors
        self.cdigits = _digits_exact(surface.colors) if surface.colors is not None else 0
        # static pieces between the per-frame v (and vn) blocks, encoded once
        self.blocks = []
        lo = np.zeros(4, dtype=np.int64)
        for i, hi in enumerate(self.ends):
            self.blocks.append(
                (
                    (int(lo[0]), int(hi[0])),
                    "".join(uv[lo[1]:hi[1]]).encode("utf-8"),
                    (int(lo[2]), int(hi[2])),
                    "".join(nrm[lo[2]:hi[2]]).encode("utf-8") if nrm else None,
                    ("".join(faces[lo[3]:hi[3]]) + (self.statement_lines[i] if i < len(st) else "")).encode(
                        "utf-8"),
                )
            )
            lo = hi

    def _vfmt(self, digits: int) -> str:
        fields = [f"%.{digits}g"] * 3
        if self.colors is not None:
            fields += [f"%.{self.cdigits}g"] * self.colors.shape[1]
        return "v " + " ".join(fields) + "\n"

    def frame_bytes(self, positions: np.ndarray, normals: np.ndarray | None, mtllib) -> bytes:
        """One frame's OBJ text, UTF-8. With ``short_digits`` set, ``v`` values are written with that many
        significant digits when they read back exactly (checked block by block), else with 17 (``%.17g``:
        ``numtext.g17_rows`` when there are no colours, the same bytes)."""
        vals = positions if self.colors is None else np.concatenate([positions, self.colors], axis=1)
        short = self.short_digits
        vfmt = self._vfmt(self.vdigits if short is None else short)
        exact = short is None and self.vdigits == 17 and self.colors is None
        parts = [f"mtllib {name}\n".encode() for name in mtllib]
        nfmt = self.nfmt
        for (a, b), uv_text, (na, nb), nrm_text, tail in self.blocks:
            if b > a:
                block = vals[a:b]
                if exact:
                    parts.append(g17_rows("v", block))
                else:
                    text = (vfmt * (b - a)) % tuple(block.ravel().tolist())
                    if short is not None:
                        back = np.fromstring(text.replace("v ", " "), sep=" ")
                        if not np.array_equal(back, block.ravel()):
                            text = (self._vfmt(17) * (b - a)) % tuple(block.ravel().tolist())
                    parts.append(text.encode("ascii"))
            parts.append(uv_text)
            if nrm_text is not None:
                parts.append(nrm_text)
            elif normals is not None and nb > na:
                parts.append(((nfmt * (nb - na)) % tuple(normals[na:nb].ravel().tolist())).encode("ascii"))
            parts.append(tail)
        return b"".join(parts)


def _mtl_outputs(surface: Surface, n_frames: int) -> tuple[list[tuple[str, ...]], dict[str, bytes]]:
    """Per written frame, the ``mtllib`` names to write, and the ``.mtl`` files to write beside them."""
    libs = list(surface.mtllib)
    if len(libs) != n_frames:
        libs = [libs[0] if libs else ()] * n_frames
    per_frame, files, clash = [], {}, []
    for names in libs:
        row = []
        for name in names:
            plain = Path(name).name if (os.path.isabs(name) or Path(name).name != name) else name
            row.append(plain)
            if name in surface.materials:
                if plain in files and files[plain] != surface.materials[name]:
                    clash.append(name)
                    continue
                files[plain] = surface.materials[name]
        per_frame.append(tuple(row))
    if clash:
        warnings.warn(
            f"material libraries {', '.join(sorted(set(clash)))} have the same file name as others with "
            "other contents; only the first is written", DroppedDataWarning, stacklevel=3,
        )
    return per_frame, files


def write_sequence(
    output, frames, surface: Surface, names, *, moved: bool = True, overwrite: bool = False, inputs=None,
    precision: int | None = None,
) -> list[Path]:
    """Write one OBJ file per frame into the folder ``output``, with the input's polygons and attributes.

    Parameters
    ----------
    output : str or PathLike
        Output folder; created if missing; refused if it is the folder of any of ``inputs``, or not empty
        unless ``overwrite`` (files with other names are left alone).
    frames : (F, N0, 3) float array
        Positions in the input's vertex order (the vertices ``surface`` indexes).
    surface : Surface
        Polygons, ``vt``/``vn`` with their per-corner indices, colours, statements, ``mtllib`` per frame and
        ``.mtl`` contents.
    names : sequence of F str
        Frame file names (basenames); a ``.off``/``.ply`` suffix becomes ``.obj``.
    moved : bool
        Positions differ from the input's: normals are recomputed for every frame from its positions
        (``sequence.recompute_normals``) in the input's layout. So are they when the input's normals
        differed between frames (``surface.extras["normals_vary"]``). Otherwise they are written as read.
    precision : int, optional
        Significant digits of ``v`` (and recomputed ``vn``) values. ``None``: exact; positions that did not
        move are written with the fewest digits (from frame 1) that read back exactly in every block of
        lines, checked per frame (17 where they do not), moved ones with 17. ``vt``, colours and
        unchanged ``vn`` are always written with the fewest digits that read back exactly.

    Returns
    -------
    list of Path, the frame files and then the ``.mtl`` files written (all-or-nothing, see
    ``atomic.AtomicFiles``). The ``.mtl`` files are written as read (texture names unchanged) under their
    file names beside the frames (a library named with a folder part is written, and named in
    ``mtllib``, by its file name only).
    """
    frames = np.asarray(frames, dtype=np.float64)
    names = list(names)
    if frames.ndim != 3 or frames.shape[2] != 3:
        raise ParameterError(f"frames must have shape (F, N, 3), got {frames.shape}")
    tri, _ = surface.triangles()
    validate_arrays(frames, tri, names)
    n = frames.shape[1]
    if surface.colors is not None and surface.colors.shape[0] != n:
        raise ParameterError(f"{surface.colors.shape[0]} vertex colours for {n} vertices")
    finals = obj_file_names(names)
    (out,) = check_outputs(folders=[output], inputs=inputs or (), overwrite=overwrite)
    surface, layout, recompute, vary = _prepared(surface, n, moved=moved, precision=precision)
    if precision is None and not moved:
        # the input's own values: as few digits as read back exactly (frame 1 decides, every block checks)
        digits = _digits_exact(frames[0])
        layout.short_digits = digits if digits < 17 else None
    mtl_per_frame, mtl_files = _mtl_outputs(surface, len(finals))
    taken = sorted(set(mtl_files) & set(finals))
    if taken:
        raise ParameterError(f"a material library is named like a frame file: {taken[0]}")
    with AtomicFiles(out) as files:
        for k, name in enumerate(finals):
            normals = frame_normals(surface, frames[k], k, moved, vary) if recompute else None
            files.write(name, _frame_bytes(layout, frames[k], normals, mtl_per_frame[k]))
        for name, payload in mtl_files.items():
            files.write(name, payload)
    return files.written


def _prepared(surface: Surface, n: int, *, moved: bool, precision: int | None):
    """``(surface, layout, recompute, vary)``: what :func:`write_sequence` and :class:`FrameStream` set up
    once for every frame (the colours sRGB-encoded, the lines that do not change formatted)."""
    vary = bool(surface.extras.get("normals_vary"))
    recompute = surface.normals is not None and (
        moved or vary or surface.normal_rule is not None or surface.normal_frames is not None
    )
    if surface.colors is not None and surface.extras.get("color_space") == "linear":
        # USD's and glTF's colours are linear; OBJ's are sRGB-encoded (Blender writes and reads them so)
        surface = dataclasses.replace(surface, colors=srgb_colors(surface),
                                      extras={k: v for k, v in surface.extras.items() if k != "color_space"})
    layout = _ObjLayout(surface, n, precision=precision, static_normals=not recompute)
    return surface, layout, recompute, vary


class FrameStream:
    """OBJ frames written into the folder ``output`` as they come, all-or-nothing: the streaming form of
    :func:`write_sequence` for moved (decoded) positions, byte for byte the same files.

    >>> with FrameStream(folder, surface, n, inputs=[mmc]) as out:    # doctest: +SKIP
    ...     for frames, names, mtllib in chunks:
    ...         out.write(frames, names, mtllib)

    ``write(frames (f, N0, 3), names (f,), mtllib (f,) tuples)`` formats each frame of a block (input
    vertex order; normals recomputed per frame) into a temporary file beside its final name; the
    ``.mtl`` files are written when the block ends, and every file is renamed to its final name only
    then (``atomic.AtomicFiles``): an error leaves no file and no temporary, and memory holds one block.
    ``written`` lists the frame files and then the ``.mtl`` files once committed.
    """

    def __init__(self, output, surface: Surface, n_vertices: int, *, overwrite: bool = False, inputs=None,
                 precision: int | None = None):
        if surface.colors is not None and surface.colors.shape[0] != n_vertices:
            raise ParameterError(f"{surface.colors.shape[0]} vertex colours for {n_vertices} vertices")
        (self.folder,) = check_outputs(folders=[output], inputs=inputs or (), overwrite=overwrite)
        self.n = int(n_vertices)
        self.surface, self.layout, self.recompute, self.vary = _prepared(
            surface, self.n, moved=True, precision=precision
        )
        self._files = AtomicFiles(self.folder)
        self._frames: set[str] = set()
        self._mtl: dict[str, bytes] = {}
        self._clash: list[str] = []
        self.written: list[Path] = []

    def __enter__(self) -> FrameStream:
        self._files.__enter__()
        return self

    def write(self, frames, names, mtllib=()) -> None:
        """Write a block of frames (see the class docstring); ``mtllib``: per frame, or empty."""
        frames = np.asarray(frames, dtype=np.float64)
        if frames.ndim != 3 or frames.shape[1:] != (self.n, 3):
            raise ParameterError(f"frames must have shape (f, {self.n}, 3), got {frames.shape}")
        tri, _ = self.surface.triangles()
        validate_arrays(frames, tri, list(names))
        finals = obj_file_names(names)
        twice = sorted(self._frames.intersection(finals))
        if twice or len(set(finals)) < len(finals):
            raise ParameterError(f"frame name {(twice or finals)[0]} is written twice")
        self._frames.update(finals)
        block = dataclasses.replace(self.surface, mtllib=tuple(mtllib))
        mtl_per_frame, mtl_files = _mtl_outputs(block, len(finals))
        for name, payload in mtl_files.items():
            if self._mtl.setdefault(name, payload) != payload:
                self._clash.append(name)
        for k, name in enumerate(finals):
            normals = frame_normals(self.surface, frames[k], k, True, self.vary) if self.recompute else None
            self._files.write(name, _frame_bytes(self.layout, frames[k], normals, mtl_per_frame[k]))

    def __exit__(self, exc_type, exc, tb) -> bool:
        try:
            if exc_type is None:
                taken = sorted(set(self._mtl) & self._frames)
                if taken:
                    raise ParameterError(f"a material library is named like a frame file: {taken[0]}")
                if self._clash:
                    warnings.warn(
                        f"material libraries {', '.join(sorted(set(self._clash)))} have the same file name "
                        "as others with other contents; only the first is written", DroppedDataWarning,
                        stacklevel=2,
                    )
                for name, payload in self._mtl.items():
                    self._files.write(name, payload)
        except BaseException as err:
            self._files.__exit__(type(err), err, err.__traceback__)
            raise
        self._files.__exit__(exc_type, exc, tb)
        self.written = list(self._files.written)
        return False


def _frame_bytes(layout: _ObjLayout, positions, normals, mtllib) -> bytes:
    return layout.frame_bytes(positions, normals, mtllib)


def _obj_bytes(vertices: np.ndarray, faces: np.ndarray, precision: int | None, header: str | None) -> bytes:
    parts = []
    if header:
        parts.append("".join(f"# {line}\n" for line in header.splitlines()).encode("ascii"))
    if precision is None:  # %.17g
        parts.append(g17_rows("v", vertices))
    else:
        p = int(precision)
        vfmt = f"v %.{p}g %.{p}g %.{p}g\n"
        parts.append(((vfmt * vertices.shape[0]) % tuple(vertices.ravel().tolist())).encode("ascii"))
    parts.append((("f %d %d %d\n" * faces.shape[0]) % tuple((faces.ravel() + 1).tolist())).encode("ascii"))
    return b"".join(parts)


def write_obj(path, vertices, faces, *, precision: int | None = None, header: str | None = None) -> None:
    """Write one triangle-mesh OBJ file atomically.

    Parameters
    ----------
    path : str or PathLike
    vertices : (N, 3) float array
    faces : (M, 3) int array, 0-based
    precision : int, optional
        Significant digits; ``None`` writes 17 (exact float64 round trip).
    header : str, optional
        Comment lines written first.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    validate_arrays(vertices[None], faces)
    atomic_write_bytes(Path(path), _obj_bytes(vertices, faces, precision, header))


def write_obj_sequence(
    outdir, frames, faces, names, *, overwrite: bool = False, inputs=None, precision: int | None = None
) -> list[Path]:
    """Write one triangle-mesh OBJ file per frame into ``outdir``; all-or-nothing, each file atomic.

    Parameters
    ----------
    outdir : str or PathLike
        Created if missing. Refused if it is the folder of any of ``inputs``, or not empty unless
        ``overwrite`` (files with other names are left alone).
    frames : (F, N, 3) float array
    faces : (M, 3) int array, 0-based
    names : sequence of F str
        File names (basenames); a ``.off``/``.ply`` suffix becomes ``.obj``.
    precision : int, optional
        Significant digits (``None``: 17, exact round trip).

    Returns
    -------
    list of Path, the files written. For polygons and attributes use :func:`write_sequence` (or
    ``exchange.write_sequence`` with an ``Animation``).
    """
    faces = np.asarray(faces, dtype=np.int64)
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise SequenceError(f"faces must have shape (M, 3), got {faces.shape}")
    return write_sequence(
        outdir, frames, triangle_surface(faces), names, moved=False, overwrite=overwrite, inputs=inputs,
        precision=precision,
    )


def _read_frame(path, frame, ref, normals) -> FrameMesh:
    """The registry's frame reader (``frame.Format.read``): :func:`read_obj_frame`."""
    return read_obj_frame(path, frame, ref, all_normals=normals)


FORMAT = Format(
    "obj", "Wavefront OBJ frames", (".obj",), frames=True, read=_read_frame, write=write_sequence,
    stream=FrameStream, note="polygons, UVs, normals, colours, groups, materials; folder outputs are OBJ",
)
