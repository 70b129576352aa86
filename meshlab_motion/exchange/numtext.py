"""Float64 values as ``%.17g`` text, vectorized: the same bytes as Python's ``"%.17g" % x``.

The text writers format exact positions with 17 significant digits (``%.17g`` reads back to the same
float64 bits). Python's ``%`` operator does it one value at a time (about 0.7 microseconds a value:
0.1 s per frame of 50,000 vertices); :func:`g17_rows` gives the same bytes from numpy arithmetic.

How: for a value ``x`` with decimal exponent ``E`` (``10**E <= |x| < 10**(E+1)``), the 17 significant
digits are the integer nearest to ``|x| * 10**(16 - E)`` (ties to even, as Python's correctly rounded
conversion). Where ``10**(16 - E)`` is a float64 exactly (``0 <= 16 - E <= 22``) the product is split
exactly into ``p + err`` (Dekker's two-product: no rounding at all), so the exponent is checked and the
rounding done on the exact value. The digits are then laid out as ``%g`` does in fixed notation
(``-4 <= E < 17``: trailing zeros and a bare decimal point dropped). Zeros (``0``, ``-0``) are formatted
here too; every other value (``|x| < 1e-4``, ``|x| >= 1e17``, not finite) goes through Python's own
``%.17g``, one value at a time (for positions of a mesh at unit scale: a handful a frame).
"""

from __future__ import annotations

import numpy as np

#: Field width: the longest ``%.17g`` text (``-1.2345678901234567e-308``: 24 characters).
WIDTH = 24
_POW10 = 10.0 ** np.arange(23)  # exact float64 values up to 1e22
_SPLIT = 134217729.0  # 2**27 + 1 (Veltkamp's split of a float64 into two 26-bit halves)
_ZERO, _POINT, _MINUS = ord("0"), ord("."), ord("-")


def _digit_table() -> np.ndarray:
    """``(10000,) uint32``: the four ASCII digits of ``0000`` .. ``9999``, the first in the lowest byte."""
    v = np.arange(10000)
    d = np.stack([v // 1000, v // 100 % 10, v // 10 % 10, v % 10], axis=1).astype(np.uint8) + _ZERO
    return np.ascontiguousarray(d).view("<u4").reshape(-1)


_DIGITS4 = _digit_table()
#: Trailing zero digits of 0 .. 9999 written with four digits (0: four).
_TRAILING4 = np.array([4] + [len(s) - len(s.rstrip("0")) for s in (f"{v:04d}" for v in range(1, 10000))],
                      dtype=np.int64)


def _two_product(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(p, err)`` with ``p = fl(a * b)`` and ``a * b == p + err`` exactly (Dekker; no overflow or
    underflow in the range used here)."""
    p = a * b
    c = _SPLIT * a
    ah = c - (c - a)
    al = a - ah
    c = _SPLIT * b
    bh = c - (c - b)
    bl = b - bh
    err = ((ah * bh - p) + ah * bl + al * bh) + al * bl
    return p, err


def _significand(a: np.ndarray, E: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(q, E, ok)``: ``q`` the 17-digit integer nearest to ``a * 10**(16 - E)`` (int64, ties to even)
    with ``E`` corrected so that ``1e16 <= q < 1e17``; ``ok`` False where that could not be done exactly
    (the caller formats those values otherwise)."""
    ok = (E >= -6) & (E <= 16)
    for _ in range(2):  # log10's exponent is off by at most one: one correction, then a check
        p, err = _two_product(a, _POW10[np.clip(16 - E, 0, 22)])
        low = (p < 1e16) | ((p == 1e16) & (err < 0))
        high = (p > 1e17) | ((p == 1e17) & (err >= 0))
        if not (low | high)[ok].any():
            break
        E = E - low + high
        ok &= (E >= -6) & (E <= 16)
    else:
        ok &= ~(low | high)
    # p is an even integer here (1e16 > 2**53): the nearest integer of p + err, ties to even, is
    # p + rint(err) (rint rounds half to even, and p's parity does not change it)
    q = np.where(ok, p, 1e16).astype(np.int64)
    q += np.where(ok, np.rint(err), 0.0).astype(np.int64)
    up = q == 10**17  # rounded up to the next power of ten: 1 followed by zeros, one exponent higher
    q[up] = 10**16
    E = E + up
    return q, E, ok


def _digits(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(digits (n, 17) uint8, last (n,) int64)``: the ASCII digits of ``q (n,) int64``
    (``1e16 <= q < 1e17``), most significant first, and the index of the last nonzero one."""
    groups = np.empty((5, q.size), dtype=np.int64)  # 1 + 4 x 4 digits
    groups[0], r = np.divmod(q, 10**16)
    groups[1], r = np.divmod(r, 10**12)
    groups[2], r = np.divmod(r, 10**8)
    groups[3], groups[4] = np.divmod(r, 10**4)
    text = np.ascontiguousarray(_DIGITS4[groups].T)  # (n, 5) uint32, little-endian: characters in order
    trailing = _TRAILING4[groups[4]]  # trailing zeros of q (its leading digit is not 0)
    zero = groups[4] == 0
    for j in (3, 2, 1):
        trailing += zero * _TRAILING4[groups[j]]
        zero &= groups[j] == 0
    return text.view(np.uint8)[:, 3:], 16 - trailing


#: Per field length ``L`` (characters after the sign column), the columns of a field that hold its
#: text (the sign column apart), as three 8-byte words: ``_KEEP[L].view(bool)`` is ``arange(24) <= L``.
_KEEP = (np.arange(WIDTH)[None, :] <= np.arange(WIDTH)[:, None]).view(np.uint64)


#: Values formatted at a time: the temporaries stay small (in cache, and reused rather than mapped
#: afresh: whole-frame temporaries made every frame cost twice as much, in page faults).
BLOCK = 1 << 13


def g17_into(out: np.ndarray, keep: np.ndarray, x: np.ndarray) -> None:
    """Write the ``%.17g`` text of every value of ``x (m,) float64`` into ``out (m, WIDTH) uint8``,
    marking its characters in ``keep (m, WIDTH) bool``: ``out[i][keep[i]]`` is ``b"%.17g" % x[i]`` (the
    other columns hold anything). Both may be views whose rows are contiguous."""
    x = np.asarray(x, dtype=np.float64).reshape(-1)
    for a in range(0, x.size, BLOCK):
        _g17_block(out[a : a + BLOCK], keep[a : a + BLOCK], x[a : a + BLOCK])


def _g17_block(out: np.ndarray, keep: np.ndarray, x: np.ndarray) -> None:
    out64, keep64 = out.view(np.uint64), keep.view(np.uint64)
    out[:, :2] = _ZERO
    length = np.ones(x.size, dtype=np.int64)  # characters after the sign column (zeros: "0")
    a = np.abs(x)
    finite = np.isfinite(a)
    nz = np.flatnonzero(finite & (a != 0.0))
    other = np.flatnonzero(~finite)
    if nz.size:
        an = a[nz]
        with np.errstate(divide="ignore", over="ignore", invalid="ignore"):
            E = np.floor(np.log10(an)).astype(np.int64)
            q, E, ok = _significand(an, E)
        ok &= (E >= -4) & (E <= 16)  # %g's fixed notation
        if not ok.all():
            other = np.concatenate([other, nz[~ok]])
            nz, q, E = nz[ok], q[ok], E[ok]
    if nz.size:
        if nz.size > 1 and E.min() != E.max():  # grouped by exponent: one layout per group
            order = np.argsort(E.astype(np.int8), kind="stable")
            nz, q, E = nz[order], q[order], E[order]
        digits, last = _digits(q)
        buf = np.full((nz.size, WIDTH), _ZERO, dtype=np.uint8)  # the fields, in this order
        blen = np.empty(nz.size, dtype=np.int64)
        bounds = np.flatnonzero(np.diff(E)) + 1
        for lo, hi in zip([0, *bounds.tolist()], [*bounds.tolist(), nz.size], strict=True):
            e, d, ls = int(E[lo]), digits[lo:hi], last[lo:hi]
            if e >= 0:  # e + 1 integer digits, the point, 16 - e fraction digits
                buf[lo:hi, 1 : e + 2] = d[:, : e + 1]
                buf[lo:hi, e + 2] = _POINT
                buf[lo:hi, e + 3 : 19] = d[:, e + 1 :]
                blen[lo:hi] = np.where(ls <= e, e + 1, ls + 2)
            else:  # "0.", -e - 1 zeros, the 17 digits
                lead = 1 - e
                buf[lo:hi, 2] = _POINT
                buf[lo:hi, lead + 1 : lead + 18] = d
                blen[lo:hi] = lead + ls + 1
        out64[nz] = buf.view(np.uint64)
        length[nz] = blen
    keep64[:] = _KEEP[length]
    keep[:, 0] = np.signbit(x)
    out[:, 0] = _MINUS
    for i in other.tolist():  # not finite, |x| < 1e-4 or >= 1e17: Python's own text
        s = b"%.17g" % float(x[i])
        out[i, : len(s)] = np.frombuffer(s, dtype=np.uint8)
        keep[i] = False
        keep[i, : len(s)] = True


def g17_rows(prefix: str, values: np.ndarray) -> bytes:
    """``((prefix + " %.17g" * k + "\\n") * n) % tuple(values.ravel())`` encoded in ASCII, from numpy.

    Parameters
    ----------
    prefix : str
        ASCII text starting every line (``"v"``, at most 6 characters), followed by a space before each
        value.
    values : (n, k) float array

    Returns
    -------
    bytes
    """
    values = np.asarray(values, dtype=np.float64)
    n, k = values.shape
    if n == 0:
        return b""
    pre = ("\n" + prefix + " ").encode("ascii")
    if len(pre) > 8:
        raise ValueError(f"prefix {prefix!r} is longer than 6 characters")
    # each value's cell: 8 bytes of head (a line's first value: "\n" prefix " " right-aligned, else " ")
    # and its field; 32 bytes, so fields go in and out as 8-byte words. Lines go block by block through
    # the same two buffers (small: in cache, no fresh pages per frame)
    rows = max(1, BLOCK // k)
    cells = np.empty((min(n, rows), k, 8 + WIDTH), dtype=np.uint8)
    mask = np.zeros(cells.shape, dtype=bool)
    cells[:, :, 8 - len(pre) : 8] = np.frombuffer(pre, dtype=np.uint8)
    mask[:, 0, 8 - len(pre) : 8] = True
    mask[:, 1:, 7] = True
    flat_values = values.reshape(-1)
    parts = []
    for a in range(0, n, rows):
        b = min(n, a + rows)
        c, m = cells[: b - a].reshape(-1, 8 + WIDTH), mask[: b - a].reshape(-1, 8 + WIDTH)
        g17_into(c[:, 8:], m[:, 8:], flat_values[a * k : b * k])
        parts.append(c[m].tobytes())
    parts[0] = parts[0][1:]  # no newline before the first line
    parts.append(b"\n")
    return b"".join(parts)
