"""Colour maps for per-vertex fields, in numpy only (no matplotlib import).

Three kinds, one per kind of field:

``sequential``  Turbo (Google, 2019): error, curvature.
``diverging``   Moreland's cool-warm (matplotlib's ``coolwarm``): signed fields such as torsion, grey
                at zero.
``categorical`` the 20 colours of matplotlib's ``tab20`` (strong ones first), cycled: segment and
                cluster ids.

Turbo and cool-warm are matplotlib's tables sampled at 33 points and interpolated linearly.

Every function takes values of any shape ``(...)`` and returns ``(..., 3) float64`` in ``[0, 1]``.
"""

from __future__ import annotations

import numpy as np

from ..errors import ParameterError

# Turbo (Google, 2019; as in matplotlib's ``turbo``) at 33 equally spaced points, interpolated linearly
# (within 0.025 of matplotlib's 256-entry table everywhere).
_TURBO = np.array(
    [
        [0.1900, 0.0718, 0.2322], [0.2250, 0.1635, 0.4510], [0.2511, 0.2524, 0.6337],
        [0.2682, 0.3382, 0.7805], [0.2763, 0.4212, 0.8912], [0.2754, 0.5011, 0.9659],
        [0.2586, 0.5796, 0.9988], [0.2138, 0.6589, 0.9796], [0.1584, 0.7355, 0.9231],
        [0.1117, 0.8057, 0.8452], [0.0927, 0.8655, 0.7623], [0.1201, 0.9119, 0.6866],
        [0.1966, 0.9490, 0.5947], [0.3051, 0.9770, 0.4899], [0.4278, 0.9942, 0.3857],
        [0.5466, 0.9991, 0.2958], [0.6436, 0.9900, 0.2336], [0.7260, 0.9647, 0.2064],
        [0.8047, 0.9245, 0.2046], [0.8753, 0.8727, 0.2155], [0.9330, 0.8124, 0.2267],
        [0.9732, 0.7468, 0.2254], [0.9931, 0.6741, 0.2035], [0.9959, 0.5870, 0.1690],
        [0.9836, 0.4929, 0.1285], [0.9580, 0.3996, 0.0883], [0.9211, 0.3149, 0.0548],
        [0.8742, 0.2453, 0.0330], [0.8161, 0.1846, 0.0181], [0.7462, 0.1310, 0.0085],
        [0.6645, 0.0844, 0.0042], [0.5710, 0.0447, 0.0053], [0.4796, 0.0158, 0.0106],
    ]
)

# matplotlib's coolwarm (Moreland) at 33 equally spaced points.
_COOLWARM = np.array(
    [
        [0.2298, 0.2987, 0.7537], [0.2664, 0.3533, 0.8016], [0.3042, 0.4069, 0.8453],
        [0.3433, 0.4594, 0.8841], [0.3837, 0.5102, 0.9178], [0.4252, 0.5591, 0.9461],
        [0.4677, 0.6056, 0.9685], [0.5108, 0.6494, 0.9851], [0.5543, 0.6901, 0.9955],
        [0.5978, 0.7273, 0.9998], [0.6408, 0.7608, 0.9978], [0.6831, 0.7900, 0.9898],
        [0.7240, 0.8149, 0.9757], [0.7634, 0.8351, 0.9557], [0.8006, 0.8504, 0.9300],
        [0.8353, 0.8605, 0.8990], [0.8674, 0.8644, 0.8626], [0.8995, 0.8475, 0.8178],
        [0.9256, 0.8255, 0.7711], [0.9455, 0.7986, 0.7231], [0.9595, 0.7670, 0.6741],
        [0.9675, 0.7308, 0.6247], [0.9697, 0.6905, 0.5751], [0.9660, 0.6461, 0.5259],
        [0.9567, 0.5980, 0.4773], [0.9417, 0.5464, 0.4297], [0.9214, 0.4914, 0.3834],
        [0.8959, 0.4331, 0.3387], [0.8654, 0.3711, 0.2958], [0.8302, 0.3047, 0.2549],
        [0.7906, 0.2314, 0.2162], [0.7468, 0.1400, 0.1800], [0.7057, 0.0156, 0.1502],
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


def _interp(table: np.ndarray, t: np.ndarray) -> np.ndarray:
    t = np.clip(np.asarray(t, dtype=np.float64), 0.0, 1.0)
    grid = np.linspace(0.0, 1.0, table.shape[0])
    return np.stack([np.interp(t, grid, table[:, c]) for c in range(3)], axis=-1)


def turbo(t: np.ndarray) -> np.ndarray:
    """Turbo colours of ``t`` (any shape, clipped to ``[0, 1]``) as ``(..., 3) float64``."""
    return _interp(_TURBO, t)


def coolwarm(t: np.ndarray) -> np.ndarray:
    """Cool-warm diverging colours of ``t`` (any shape, clipped to ``[0, 1]``), ``(..., 3) float64``."""
    return _interp(_COOLWARM, t)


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
