"""The encoder: Animation -> analysis -> per-cluster (DCT x GFT) coefficients -> quantized -> file.

Rate control (one of):

* ``step``: the quantization step, in coordinate units of the orthonormal transform domain;
* ``quality``: ``step = bbox_diagonal * 2**-quality`` (default ``DEFAULT_QUALITY``);
* ``target_kg``: the largest step whose *decoded* file has KG error <= the target (bisection on the
  step in log scale; the final file is decoded again with :func:`decode.decode_bytes` to check);
* ``target_bpvf``: the finest step whose file holds at most ``target_bpvf`` bits per vertex per frame
  (vertices of the input files).
"""

from __future__ import annotations

import struct
import time
import zlib
from dataclasses import dataclass, field

import numpy as np

from .. import metrics
from ..errors import ParameterError
from ..sequence import Animation, restore_input_order
from . import attributes, bitplane
from .bitstream import (
    BASIS_GFT_COMBINATORIAL,
    CODER_BITPLANE_CONTEXT,
    SECTION_ATTRIBUTES,
    SECTION_CLEANING,
    SECTION_COEFFICIENTS,
    SECTION_CONNECTIVITY,
    SECTION_HEADER,
    SECTION_INDEX,
    SECTION_LABELS,
    SECTION_NAMES,
    SECTION_NAMES_BY_ID,
    SECTION_TEMPORAL,
    TEMPORAL_DCT,
    TEMPORAL_KLT,
    TEMPORAL_NONE,
    Header,
    pack_header,
    write_container,
)
from .connectivity import encode_faces
from .entropy import encode_uints, write_uvarints, zigzag
from .quantize import dequantize, quantize
from .records import encode_cleaning, encode_labels, encode_names
from .transform import (
    KG_EXACT_MARGIN,
    build_bases,
    coefficient_kg,
    derive_clean_faces,
    forward_cluster,
    inverse_cluster,
    klt_basis,
    klt_bits,
    klt_quantize,
    layout_of,
    temporal_basis,
)

DEFAULT_QUALITY = 11.0

#: Method parameters ``compress -o`` uses unless given: one temporal cluster (one temporal KLT over all
#: frames compacts the motion better than three), one k-means segment split into connected pieces of at
#: most 1000 vertices. Measured with benchmarks/rd.py: horse-gallop 1.485 bpvf at KG 0.2 %, cow 1.866 bpvf
#: at KG 0.5 %, against 2.119 and 2.138 with the method's defaults (S = 3, K = 8, pieces <= 500).
RECOMMENDED_PARAMS = {"clusters": 1, "segments": 1, "max_segment_vertices": 1000}


def header_fraction(x: float) -> float:
    """``x`` as the header stores it (a multiple of 2**-16): encoder and decoder use this value."""
    return round(float(x) * 65536) / 65536


DEFAULT_ROUNDING = header_fraction(0.15)
DEFAULT_BIAS = header_fraction(0.45)
TEMPORAL_IDS = {"klt": TEMPORAL_KLT, "dct": TEMPORAL_DCT, "none": TEMPORAL_NONE}
DEFAULT_TEMPORAL = "klt"
#: Leakage budgets tried besides ``transform.KLT_LEAKAGE`` once the KLT columns are chosen.
KLT_LEAKAGE_CHOICES = (0.03, 0.3, 0.6)


@dataclass
class Prepared:
    """Everything that does not depend on the quantization step (reused by rate control)."""

    anim: Animation
    analysis: object
    bases: list
    coeffs: list  # per cluster (T_c, N, 3) float64 (GFT only for the KLT, else GFT + DCT/none)
    klt: list  # per cluster (V (T, T), energies (T,)) for the KLT, else None
    temporal: int
    fixed_sections: dict  # section id -> bytes (everything but header, index, coefficients)
    seconds: dict = field(default_factory=dict)
    k1: list | None = None  # per cluster, KLT columns sent (the rest: DCT complement); None = all
    leakage: float | None = None  # KLT column precision budget (None: transform.KLT_LEAKAGE)


def prepare(
    anim: Animation,
    params,
    *,
    analysis=None,
    temporal: str = DEFAULT_TEMPORAL,
    progress=None,
    exact_attributes: bool = False,
) -> Prepared:
    """Analysis, bases, transform and the step-independent sections of a file.

    ``exact_attributes`` stores UVs bit-exact (see ``attributes.encode_surface``) instead of within
    1/8192 of their range."""
    from ..method import analyse

    if temporal not in TEMPORAL_IDS:
        raise ParameterError(f"temporal transform must be one of {sorted(TEMPORAL_IDS)}, got {temporal!r}")
    tid = TEMPORAL_IDS[temporal]
    sec: dict = {}
    t = time.perf_counter()
    if analysis is None:
        analysis = analyse(anim, params, seconds=sec, progress=progress)
    sec["analysis"] = time.perf_counter() - t
    t = time.perf_counter()
    labels = [np.asarray(s, dtype=np.int64) for s in analysis.segment_labels]
    bases = build_bases(anim.faces, labels)
    sec["bases"] = time.perf_counter() - t
    t = time.perf_counter()
    fl = np.asarray(analysis.frame_labels, dtype=np.int64)
    coeffs, klt = [], []
    for c in range(len(labels)):
        J = np.flatnonzero(fl == c)
        C = forward_cluster(anim.frames[J], bases[c], TEMPORAL_NONE if tid == TEMPORAL_KLT else tid)
        coeffs.append(C)
        klt.append(klt_basis(C) if tid == TEMPORAL_KLT else None)
    sec["transform"] = time.perf_counter() - t
    t = time.perf_counter()
    cl = anim.cleaning
    fixed = {
        SECTION_NAMES: encode_names(anim.names),
        SECTION_CONNECTIVITY: encode_faces(cl.original_faces),
        SECTION_LABELS: encode_labels(fl, labels, anim.faces),
    }
    derived = derive_clean_faces(cl.original_faces, cl.to_clean)
    record = encode_cleaning(cl.to_clean, cl.removed_positions, cl.is_identity)
    cleaning = write_uvarints([len(record)]) + record
    if np.array_equal(derived, anim.faces):
        cleaning += b"\x00"
    else:  # cleaned faces not derivable from the input faces: store them too
        cleaning += b"\x01" + encode_faces(anim.faces)
    fixed[SECTION_CLEANING] = cleaning
    surface = anim.surface if anim.surface is not None and not anim.surface.is_plain else None
    fixed[SECTION_ATTRIBUTES] = (
        attributes.encode_surface(
            surface,
            cl.n_original,
            exact=exact_attributes,
            original_faces=cl.original_faces,
            n_frames=anim.n_frames,
        )
        if surface is not None
        else b""
    )
    sec["side_info"] = time.perf_counter() - t
    return Prepared(anim, analysis, bases, coeffs, klt, tid, fixed, sec)


@dataclass
class Quantized:
    """The step-dependent part: quantized coefficients and, for the KLT, the sent temporal bases."""

    Qs: list  # per cluster (rows_c, N, 3) int64 (rows_c temporal rows coded, T_c without the KLT)
    tq: list  # per cluster (T, k1) int64 quantized KLT columns, or None
    tbits: list  # per cluster (k1,) int64, or None
    rows: list  # per cluster, temporal rows coded
    tbasis: list  # per cluster (T, rows) float64 orthonormal basis the decoder rebuilds, or None


def _quantize_all(prep: Prepared, step: float, rounding: float, k1s: list | None = None) -> Quantized:
    k1s = prep.k1 if k1s is None else k1s
    out = Quantized([], [], [], [], [])
    for c, (C, kl) in enumerate(zip(prep.coeffs, prep.klt, strict=True)):
        if kl is None:
            out.Qs.append(quantize(C, step, rounding))
            out.tq.append(None)
            out.tbits.append(None)
            out.rows.append(C.shape[0])
            out.tbasis.append(None)
            continue
        V, energies = kl
        T = C.shape[0]
        k1 = T if k1s is None else min(int(k1s[c]), T)
        bits = klt_bits(energies[:k1], step, C.shape[1] * 3, prep.leakage)
        q = klt_quantize(V[:, :k1], bits)
        B = temporal_basis(q, bits, T, T)
        Q = quantize((B.T @ C.reshape(T, -1)).reshape(C.shape), step, rounding)
        nz = np.flatnonzero(np.abs(Q).reshape(T, -1).max(axis=1) > 0)
        rows = int(nz[-1]) + 1 if nz.size else 1
        k1 = min(k1, rows)
        out.Qs.append(Q[:rows])
        out.tq.append(q[:, :k1])
        out.tbits.append(bits[:k1])
        out.rows.append(rows)
        out.tbasis.append(temporal_basis(q[:, :k1], bits[:k1], T, rows))
    return out


def temporal_section(qz: Quantized) -> bytes:
    """TEMPORAL section: per KLT cluster ``k1`` (columns sent), ``rows`` (temporal rows coded), ``k1``
    column bit counts, the quantized columns (column by column, second differences along time,
    zigzag, :func:`entropy.encode_uints`)."""
    out = []
    for q, bits, rows in zip(qz.tq, qz.tbits, qz.rows, strict=True):
        if q is None:
            continue
        d2 = np.diff(np.diff(q.T, axis=1, prepend=0), axis=1, prepend=0)
        blob = encode_uints(zigzag(d2.ravel()))
        out.append(
            write_uvarints([q.shape[1], rows]) + write_uvarints(bits) + write_uvarints([len(blob)]) + blob
        )
    return b"".join(out)


def choose_klt_columns(prep: Prepared, step: float, rounding: float, bias: float, log: dict) -> list:
    """KLT columns to send per cluster: the candidate (all, then halving: ..., 4, 2, 1, 0) of smallest
    file; the search stops once two candidates in a row are larger than the best (sizes are unimodal
    in practice)."""
    Tmax = max(C.shape[0] for C in prep.coeffs)
    cands = sorted({0, Tmax} | {1 << i for i in range(Tmax.bit_length()) if 1 << i < Tmax}, reverse=True)
    sizes, tried = [], []
    worse = 0
    for k in cands:
        data, _ = assemble(
            prep, step, rounding, bias, _quantize_all(prep, step, rounding, [k] * len(prep.coeffs))
        )
        worse = worse + 1 if sizes and len(data) > min(sizes) else 0
        sizes.append(len(data))
        tried.append(k)
        if worse >= 2:
            break
    best = tried[int(np.argmin(sizes))]
    for k in sorted({best + best // 2, (best * 3) // 4} - set(tried)):  # between the powers of two
        if 0 < k < Tmax:
            data, _ = assemble(
                prep, step, rounding, bias, _quantize_all(prep, step, rounding, [k] * len(prep.coeffs))
            )
            sizes.append(len(data))
            tried.append(k)
    best = tried[int(np.argmin(sizes))]
    cands = tried
    log["klt_columns"] = {"candidates": cands, "bytes": sizes, "chosen": best}
    k1 = [min(best, C.shape[0]) for C in prep.coeffs]
    # column precision: the leakage budget of smallest file (the default was measured above)
    base = min(sizes)
    leaks = {None: base}
    for leak in KLT_LEAKAGE_CHOICES:
        prep.leakage = leak
        data, _ = assemble(prep, step, rounding, bias, _quantize_all(prep, step, rounding, k1))
        leaks[leak] = len(data)
    prep.leakage = min(leaks, key=lambda x: leaks[x])
    log["klt_leakage"] = {"bytes": {str(k): v for k, v in leaks.items()}, "chosen": prep.leakage}
    return k1


def reconstruct(prep: Prepared, qz: Quantized, step: float, rounding: float, bias: float) -> np.ndarray:
    """Frames ``(F, N, 3)`` the decoder rebuilds from fully decoded quantized coefficients."""
    anim = prep.anim
    out = np.empty_like(anim.frames)
    fl = np.asarray(prep.analysis.frame_labels)
    for c, Q in enumerate(qz.Qs):
        C = dequantize(Q, step, rounding, bias, 0)
        out[fl == c] = inverse_cluster(C, prep.bases[c], prep.temporal, anim.n_vertices, qz.tbasis[c])
    return out


def assemble(prep: Prepared, step: float, rounding: float, bias: float, qz=None) -> tuple[bytes, dict]:
    """The file for one step, and its report (bytes by section)."""
    anim = prep.anim
    if qz is None:
        qz = _quantize_all(prep, step, rounding)
    Qs = qz.Qs
    t = time.perf_counter()
    layouts = [layout_of(b, Q.shape[0]) for b, Q in zip(prep.bases, Qs, strict=True)]
    P, levels, chunks = bitplane.encode_planes(Qs, layouts)
    t_code = time.perf_counter() - t
    S = len(Qs)
    header = Header(
        n_frames=anim.n_frames,
        n_vertices=anim.n_vertices,
        n_original=anim.cleaning.n_original,
        n_faces=anim.n_faces,
        n_original_faces=int(anim.cleaning.original_faces.shape[0]),
        n_clusters=S,
        n_planes=P,
        temporal=prep.temporal,
        basis=BASIS_GFT_COMBINATORIAL,
        coder=CODER_BITPLANE_CONTEXT,
        step=float(step),
        rounding=rounding,
        bias=bias,
        max_segment=max(b.size for bs in prep.bases for b in bs),
    )
    lengths = np.array([[len(b) for b in row] for row in chunks], dtype=np.int64).reshape(P, S)
    crcs = [zlib.crc32(b) for row in chunks for b in row if len(b)]
    lev_blob = bitplane.pack_levels(levels)
    index = (
        write_uvarints([P, S, bitplane.N_CONTEXTS, len(lev_blob)])
        + lev_blob
        + write_uvarints(lengths.ravel())
        + struct.pack(f"<{len(crcs)}I", *crcs)
    )
    coeff = b"".join(b for row in chunks for b in row)
    sections = [
        (SECTION_HEADER, pack_header(header)),
        (SECTION_NAMES, prep.fixed_sections[SECTION_NAMES]),
        (SECTION_CONNECTIVITY, prep.fixed_sections[SECTION_CONNECTIVITY]),
        (SECTION_CLEANING, prep.fixed_sections[SECTION_CLEANING]),
        (SECTION_ATTRIBUTES, prep.fixed_sections[SECTION_ATTRIBUTES]),
        (SECTION_LABELS, prep.fixed_sections[SECTION_LABELS]),
        (SECTION_TEMPORAL, temporal_section(qz)),
        (SECTION_INDEX, index),
        (SECTION_COEFFICIENTS, coeff),
    ]
    data = write_container(sections)
    by_section = {SECTION_NAMES_BY_ID[sid]: len(p) for sid, p in sections}
    by_section["container"] = len(data) - sum(by_section.values())
    report = {
        "bytes": len(data),
        "bpvf": bpvf(len(data), anim.n_frames, anim.cleaning.n_original),
        "bytes_by_section": by_section,
        "step": float(step),
        "planes": P,
        "seconds_coding": t_code,
    }
    return data, report


def input_kg(anim: Animation, frames: np.ndarray) -> float:
    """KG error (percent) of cleaned ``frames`` against ``anim``, over the vertices of the input files
    (``sequence.restore_input_order``: merged duplicates counted as often as the input lists them,
    removed vertices exact); the plain KG when nothing was cleaned."""
    cl = anim.cleaning
    if cl.is_identity:
        return metrics.kg_error(anim.frames, frames)
    return metrics.kg_error(restore_input_order(anim.frames, cl), restore_input_order(frames, cl))


def bpvf(n_bytes: int, n_frames: int, n_vertices: int) -> float:
    """Bits per vertex per frame of a file of ``n_bytes``."""
    return 8.0 * n_bytes / (n_frames * n_vertices)


def _check_rate_args(step, quality, target_kg, target_bpvf):
    given = [
        n
        for n, v in (
            ("step", step),
            ("quality", quality),
            ("target_kg", target_kg),
            ("target_bpvf", target_bpvf),
        )
        if v is not None
    ]
    if len(given) > 1:
        raise ParameterError(f"give at most one of step, quality, target_kg, target_bpvf (got {given})")
    for name, v in (("step", step), ("target_kg", target_kg), ("target_bpvf", target_bpvf)):
        if v is not None and not (np.isfinite(v) and v > 0):
            raise ParameterError(f"{name} must be a positive number, got {v}")
    if quality is not None and not (np.isfinite(quality) and 0 <= quality <= 40):
        raise ParameterError(f"quality must be in [0, 40], got {quality}")


def encode_animation(
    anim: Animation,
    params,
    *,
    step: float | None = None,
    quality: float | None = None,
    target_kg: float | None = None,
    target_bpvf: float | None = None,
    analysis=None,
    temporal: str = DEFAULT_TEMPORAL,
    rounding: float = DEFAULT_ROUNDING,
    bias: float = DEFAULT_BIAS,
    return_report: bool = False,
    progress=None,
    exact_attributes: bool = False,
):
    """Compress an animation to the bytes of an ``.mmc`` file.

    Parameters
    ----------
    anim : Animation
        ``frames (F, N, 3)``, ``faces (M, 3)``, names, cleaning record.
    params : method.Params
        Method parameters (clusters, segments, alpha, seeds, ...).
    step, quality, target_kg, target_bpvf : float, optional
        Rate control, at most one (see the module docstring); default ``quality=DEFAULT_QUALITY``.
    analysis : method.Analysis, optional
        Reuse an analysis already computed for ``anim`` with ``params``.
    temporal : {"klt", "dct", "none"}
        Transform along time inside each temporal cluster: a temporal PCA whose basis is sent
        (default), an orthonormal DCT-II, or none.
    rounding, bias : float
        Quantizer rounding offset and reconstruction point (see ``quantize``).
    return_report : bool
        Also return a JSON-ready dict: ``bytes``, ``bpvf``, ``bytes_by_section``, ``step``, ``kg``
        (of the decoded file vs ``anim.frames``, over the input's vertices: :func:`input_kg`),
        seconds.

    Returns
    -------
    bytes, or (bytes, dict) with ``return_report``
    """
    if not isinstance(anim, Animation):
        raise ParameterError(f"anim must be an Animation, got {type(anim).__name__}")
    _check_rate_args(step, quality, target_kg, target_bpvf)
    if not 0.0 <= rounding <= 0.5 or not 0.0 <= bias <= 1.0:
        raise ParameterError(f"rounding must be in [0, 0.5] and bias in [0, 1], got {rounding}, {bias}")
    rounding, bias = header_fraction(rounding), header_fraction(bias)
    t0 = time.perf_counter()
    prep = prepare(
        anim, params, analysis=analysis, temporal=temporal, progress=progress,
        exact_attributes=exact_attributes,
    )
    diag = max(anim.bbox_diagonal(), 1e-300)
    search = {}
    klt = prep.temporal == TEMPORAL_KLT
    if target_kg is not None:
        step = _step_for_kg(prep, target_kg, rounding, bias, diag, search, iters=4 if klt else 8)
        if klt:  # choose the KLT columns at that step, then search the step again with them
            prep.k1 = choose_klt_columns(prep, step, rounding, bias, search)
            q1 = -np.log2(step / diag)
            step = _step_for_kg(prep, target_kg, rounding, bias, diag, search, q0=q1, d0=0.25, iters=7)
    elif target_bpvf is not None:
        if klt:
            prep.k1 = choose_klt_columns(prep, diag * 2.0**-DEFAULT_QUALITY, rounding, bias, search)
        step = _step_for_bpvf(prep, target_bpvf, rounding, bias, diag, search)
    else:
        if step is None:
            step = diag * 2.0 ** -(DEFAULT_QUALITY if quality is None else quality)
        if klt:
            prep.k1 = choose_klt_columns(prep, step, rounding, bias, search)
    data, report = assemble(prep, step, rounding, bias)
    if target_bpvf is not None and report["bpvf"] > target_bpvf:  # pragma: no cover - search guarantees
        raise ParameterError(f"cannot reach {target_bpvf} bpvf")
    report["seconds_encode"] = time.perf_counter() - t0
    if target_kg is not None or return_report:
        from .decode import decode_bytes

        dec = decode_bytes(data, _bases=prep.bases)
        kg = input_kg(anim, dec.animation.frames)
        report["kg"] = kg
        if target_kg is not None and kg > target_kg:
            # bisection ran on the same reconstruction, so this only guards against surprises
            while kg > target_kg:
                step *= 0.9
                data, report = assemble(prep, step, rounding, bias)
                dec = decode_bytes(data, _bases=prep.bases)
                kg = input_kg(anim, dec.animation.frames)
                report["kg"] = kg
    report["seconds"] = dict(prep.seconds)
    report["rate_search"] = search
    return (data, report) if return_report else data


def _boundary(
    ok,
    q0: float,
    ok_above: bool,
    log: list,
    *,
    lo: float = 0.0,
    hi: float = 40.0,
    iters: int = 8,
    d0: float = 2.0,
):
    """Bisection in quality ``q`` (``step = diag * 2**-q``) for a monotone predicate.

    ``ok_above``: ``ok(q)`` holds for every q above the boundary (KG target) -- else below it (rate
    target). Returns the q on the ok side of the boundary closest to it, or None if never ok.
    """
    d = d0 if ok_above else -d0  # direction towards "ok"
    q = q0
    first = ok(q)
    log.append([q, first])
    # Bracket the boundary: walk away from "ok" while ok, towards it while not.
    good_q, bad_q = (q, None) if first else (None, q)
    walk = -d if first else d
    while (bad_q if first else good_q) is None:
        q += walk
        if not lo <= q <= hi:
            return good_q
        g = ok(q)
        log.append([q, g])
        if g:
            good_q = q
        else:
            bad_q = q
    for _ in range(iters):
        mid = 0.5 * (good_q + bad_q)
        g = ok(mid)
        log.append([mid, g])
        if g:
            good_q = mid
        else:
            bad_q = mid
    return good_q


def _step_for_kg(
    prep, target, rounding, bias, diag, log, q0: float = DEFAULT_QUALITY, d0: float = 2.0, iters: int = 8
) -> float:
    """Largest step whose reconstruction has KG <= target (over the input's vertices)."""
    evals = log.setdefault("kg_evaluations", [])

    def ok(q):
        step = diag * 2.0**-q
        qz = _quantize_all(prep, step, rounding)
        e = coefficient_kg(prep, qz, step, rounding, bias)  # no inverse GFT; exact near the target:
        if e is None or abs(e - target) <= KG_EXACT_MARGIN * target:
            e = input_kg(prep.anim, reconstruct(prep, qz, step, rounding, bias))
        evals.append([q, e])
        return e <= target

    q = _boundary(ok, q0, True, log.setdefault("kg_steps", []), d0=d0, iters=iters)
    if q is None:
        raise ParameterError(f"target KG {target} cannot be reached even at the finest step")
    return diag * 2.0**-q


def _step_for_bpvf(prep, target, rounding, bias, diag, log) -> float:
    """Finest step whose whole file is <= target bpvf."""
    anim = prep.anim
    evals = log.setdefault("bpvf_evaluations", [])

    def ok(q):
        _, rep = assemble(prep, diag * 2.0**-q, rounding, bias)
        evals.append([q, rep["bpvf"]])
        return rep["bpvf"] <= target

    q = _boundary(ok, DEFAULT_QUALITY, False, log.setdefault("bpvf_steps", []), iters=6)
    if q is None:
        fixed = sum(len(b) for b in prep.fixed_sections.values())
        raise ParameterError(
            f"target {target} bpvf cannot be reached: the side information alone (connectivity, "
            f"labels, names, cleaning map: {fixed} bytes) is "
            f"{bpvf(fixed, anim.n_frames, anim.cleaning.n_original):.3f} bpvf"
        )
    return diag * 2.0**-q
