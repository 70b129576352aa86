"""Colour maps for per-vertex fields, in numpy only (no matplotlib import).

Three kinds, one per kind of field:

``sequential``  Turbo (Google, 2019), from its published polynomial approximation: error, curvature.
``diverging``   Moreland's cool-warm (matplotlib's ``coolwarm``), sampled at 17 points and
                interpolated linearly: signed fields such as torsion, white-grey at zero.
``categorical`` the 20 colours of matplotlib's ``tab20`` (strong ones first), cycled: segment and cluster ids.

Every function takes values of any shape ``(...)`` and returns ``(..., 3) float64`` in ``[0, 1]``.
"""

from __future__ import annotations

import numpy as np

from .errors import ParameterError

# Turbo polynomial approximation (Ruofei Du / Google AI blog, 2019): colour = sum_k c_k x^k, k = 0..5.
_TURBO_COEFFS = np.array(
    [
        # red           green          blue
        [0.13572138, 0.09140261, 0.10667330],
        [4.61539260, 2.19418839, 12.64194608],
        [-42.66032258, 4.84296658, -60.58204836],
        [132.13108234, -14.18503333, 110.36276771],
        [-152.94239396, 4.27729857, -89.90310912],
        [59.28637943, 2.82956604, 27.34824973],
    ]
)

# matplotlib's coolwarm at 17 equally spaced points (0, 1/16, ..., 1).
_COOLWARM = np.array(
    [
        [0.2298, 0.2987, 0.7537], [0.3042, 0.4069, 0.8453], [0.3837, 0.5102, 0.9178],
        [0.4677, 0.6056, 0.9685], [0.5543, 0.6901, 0.9955], [0.6408, 0.7608, 0.9978],
        [0.7240, 0.8149, 0.9757], [0.8006, 0.8504, 0.9300], [0.8674, 0.8644, 0.8626],
        [0.9256, 0.8255, 0.7711], [0.9595, 0.7670, 0.6741], [0.9697, 0.6905, 0.5751],
        [0.9567, 0.5980, 0.4773], [0.9214, 0.4914, 0.3834], [0.8654, 0.3711, 0.2958],
        [0.7906, 0.2314, 0.2162], [0.7057, 0.0156, 0.1502],
    ]
)

# matplotlib's tab20 qualitative palette, reordered: the 10 strong colours first, then their light pairs,
# so that neighbouring ids (0, 1, 2, ...) get clearly different colours.
_TAB20_MPL = np.array(
    [
        [0.1216, 0.4667, 0.7059], [0.6824, 0.7804, 0.9098], [1.0, 0.498, 0.0549], [1.0, 0.7333, 0.4706],
        [0.1725, 0.6275, 0.1725], [0.5961, 0.8745, 0.5412], [0.8392, 0.1529, 0.1569],
        [1.0, 0.5961, 0.5882], [0.5804, 0.4039, 0.7412], [0.7725, 0.6902, 0.8353],
        [0.549, 0.3373, 0.2941], [0.7686, 0.6118, 0.5804], [0.8902, 0.4667, 0.7608],
        [0.9686, 0.7137, 0.8235], [0.498, 0.498, 0.498], [0.7804, 0.7804, 0.7804],
        [0.7373, 0.7412, 0.1333], [0.8588, 0.8588, 0.5529], [0.0902, 0.7451, 0.8118],
        [0.6196, 0.8549, 0.898],
    ]
)
_TAB20 = np.concatenate([_TAB20_MPL[0::2], _TAB20_MPL[1::2]])

KINDS = ("sequential", "diverging", "categorical")


def turbo(t: np.ndarray) -> np.ndarray:
    """Turbo colours of ``t`` (any shape, clipped to ``[0, 1]``) as ``(..., 3) float64``."""
    t = np.clip(np.asarray(t, dtype=np.float64), 0.0, 1.0)
    powers = t[..., None] ** np.arange(6)  # (..., 6)
    return np.clip(powers @ _TURBO_COEFFS, 0.0, 1.0)


def coolwarm(t: np.ndarray) -> np.ndarray:
    """Cool-warm diverging colours of ``t`` (any shape, clipped to ``[0, 1]``), ``(..., 3) float64``."""
    t = np.clip(np.asarray(t, dtype=np.float64), 0.0, 1.0)
    grid = np.linspace(0.0, 1.0, _COOLWARM.shape[0])
    return np.stack([np.interp(t, grid, _COOLWARM[:, c]) for c in range(3)], axis=-1)


def categorical(labels: np.ndarray) -> np.ndarray:
    """Qualitative colours of integer ``labels`` (any shape), cycling through 20, ``(..., 3) float64``."""
    labels = np.asarray(labels)
    idx = np.mod(np.rint(labels).astype(np.int64), _TAB20.shape[0])
    return _TAB20[idx]


def apply(values: np.ndarray, lo: float, hi: float, kind: str = "sequential") -> np.ndarray:
    """Colours of ``values`` (any shape) on the fixed scale ``[lo, hi]`` of the given ``kind``.

    Parameters
    ----------
    values : (...) float array
    lo, hi : float
        Scale range; values outside are clipped. Ignored for ``categorical`` (labels map directly).
    kind : {"sequential", "diverging", "categorical"}

    Returns
    -------
    (..., 3) float64 array in ``[0, 1]``.
    """
    if kind not in KINDS:
        raise ParameterError(f"colour map kind must be one of {KINDS}, got {kind!r}")
    values = np.asarray(values, dtype=np.float64)
    if kind == "categorical":
        return categorical(values)
    span = float(hi) - float(lo)
    t = (values - lo) / span if span > 0 else np.zeros_like(values)
    return turbo(t) if kind == "sequential" else coolwarm(t)


def to_uint8(colors: np.ndarray) -> np.ndarray:
    """``(..., 3)`` colours in ``[0, 1]`` as ``uint8`` (rounded)."""
    return np.rint(np.clip(np.asarray(colors, dtype=np.float64), 0.0, 1.0) * 255.0).astype(np.uint8)
