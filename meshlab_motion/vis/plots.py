"""Matplotlib figures (PNG): per-frame KG error with the temporal clusters, rate-distortion curves.

matplotlib is imported inside the functions, with the non-interactive Agg backend, so importing this
module (or the package) stays cheap and works without a display.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import ParameterError
from ..exchange.atomic import atomic_write_bytes
from . import colormap


def _save(fig, path) -> Path:
    """``fig`` as a PNG at ``path``, written atomically (``exchange.atomic``); the figure is closed."""
    import io

    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    return atomic_write_bytes(path, buf.getvalue())


def _pyplot():
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def cluster_spans(frame_labels: np.ndarray) -> list[tuple[int, int, int]]:
    """Runs of equal labels: ``[(start, stop, label), ...]`` with ``stop`` exclusive (frame indices)."""
    labels = np.asarray(frame_labels, dtype=np.int64)
    if labels.ndim != 1 or labels.size == 0:
        raise ParameterError(f"frame labels must be a non-empty (F,) array, got shape {labels.shape}")
    cut = np.flatnonzero(np.diff(labels)) + 1
    starts = np.concatenate([[0], cut])
    stops = np.concatenate([cut, [labels.size]])
    return [(int(a), int(b), int(labels[a])) for a, b in zip(starts, stops, strict=True)]


def per_frame_kg_plot(per_frame_kg, frame_labels, path, *, title: str | None = None) -> Path:
    """Plot the KG error of every frame with the temporal clusters shaded on the time axis.

    Parameters
    ----------
    per_frame_kg : (F,) float array
        KG error of each frame, in percent.
    frame_labels : (F,) int array
        Temporal cluster of each frame.
    path : path
        PNG file to write (its folder is created).
    title : str, optional

    Returns
    -------
    Path of the PNG.
    """
    kg = np.asarray(per_frame_kg, dtype=np.float64)
    labels = np.asarray(frame_labels, dtype=np.int64)
    if kg.ndim != 1 or kg.shape != labels.shape:
        raise ParameterError(f"per-frame KG error {kg.shape} and frame labels {labels.shape} must be (F,)")
    plt = _pyplot()
    frames = np.arange(1, kg.size + 1)
    fig, ax = plt.subplots(figsize=(8, 3.2), dpi=100)
    seen = set()
    for start, stop, lab in cluster_spans(labels):
        color = colormap.categorical(lab)
        ax.axvspan(start + 0.5, stop + 0.5, color=color, alpha=0.18, lw=0,
                   label=None if lab in seen else f"cluster {lab}")
        seen.add(lab)
    ax.plot(frames, kg, color="black", lw=1.4, marker="o", ms=2.5)
    ax.set_xlim(0.5, kg.size + 0.5)
    ax.set_xlabel("frame")
    ax.set_ylabel("KG error (%)")
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    if title:
        ax.set_title(title)
    ax.legend(loc="lower right", fontsize=8, ncol=min(len(seen), 6), framealpha=0.8)
    fig.tight_layout()
    return _save(fig, path)


def curves_from_points(points, *, rate: str = "bpvf", distortion: str = "kg", by: str = "codec") -> dict:
    """Group operating points (dicts, e.g. a sweep's JSON rows) into ``{name: (rates, distortions)}``."""
    curves: dict = {}
    for row in points:
        try:
            name, r, d = str(row[by]), float(row[rate]), float(row[distortion])
        except (KeyError, TypeError, ValueError) as exc:
            msg = f"operating point {row!r} lacks a numeric {rate!r}/{distortion!r} or {by!r}"
            raise ParameterError(msg) from exc
        rs, ds = curves.setdefault(name, ([], []))
        rs.append(r)
        ds.append(d)
    return {k: (np.array(v[0]), np.array(v[1])) for k, v in curves.items()}


def pareto_front(rates: np.ndarray, distortions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The points no other point beats in both rate and distortion, sorted by rate: ``(rates, dists)``."""
    r = np.asarray(rates, dtype=np.float64)
    d = np.asarray(distortions, dtype=np.float64)
    order = np.lexsort((d, r))
    r, d = r[order], d[order]
    keep = d < np.minimum.accumulate(np.r_[np.inf, d[:-1]])
    return r[keep], d[keep]


def rd_curve_plot(curves: dict, path, *, title: str | None = None, rate_label: str = "rate (bpvf)",
                  distortion_label: str = "KG error (%)", log_distortion: bool = False,
                  pareto: bool = False) -> Path:
    """Plot rate-distortion curves, one line per method.

    Parameters
    ----------
    curves : dict[str, (rates (P,), distortions (P,))]
        For each method name, its operating points (any order; sorted by rate for the line).
    path : path
        PNG file to write.
    title, rate_label, distortion_label : str
    log_distortion : bool
        Logarithmic distortion axis.
    pareto : bool
        Draw each method's Pareto front (its best settings) instead of every point.

    Returns
    -------
    Path of the PNG.
    """
    if not curves:
        raise ParameterError("no rate-distortion curves to plot")
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6, 4), dpi=100)
    for i, (name, (rates, dists)) in enumerate(curves.items()):
        r = np.asarray(rates, dtype=np.float64)
        d = np.asarray(dists, dtype=np.float64)
        if r.shape != d.shape or r.ndim != 1:
            raise ParameterError(f"curve {name!r}: rates {r.shape} and distortions {d.shape} must be (P,)")
        if pareto:
            r, d = pareto_front(r, d)
        order = np.argsort(r)
        ax.plot(r[order], d[order], marker="o", ms=4, lw=1.5, color=colormap.categorical(i), label=name)
    ax.set_xlabel(rate_label)
    ax.set_ylabel(distortion_label)
    if log_distortion:
        ax.set_yscale("log")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=9)
    if title:
        ax.set_title(title)
    fig.tight_layout()
    return _save(fig, path)
