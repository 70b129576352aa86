"""Rate control: which quantization step every fragment takes (see ``docs/codec.md``).

The file's :class:`~meshlab_motion.codec.options.RateTarget` becomes one *fragment rate* of one kind
(:func:`fragment_rate`), and every decision that depends on the kind is a method of it -- one dispatch,
not a test of the kind wherever it matters:

* :class:`FixedStep` (``step``, ``quality``): the same step for every fragment (``quality``: the bbox
  diagonal of every frame times ``2**-quality``);
* :class:`KGTarget` (``target_kg``): the decoded file has KG error <= the target over the input's
  vertices. With ``rate_scope="global"`` a first pass measures every fragment's error curve
  (:meth:`KGTarget.error_curve`), one common step makes the errors add up to the target
  (:func:`common_step_budgets`), and each fragment's error at that step is its budget (equal slope:
  the cheapest way to a total error); ``"fragment"``: every fragment meets the target on its own
  frames. Per fragment a secant search in quality (:func:`lowest_quality`) measures the error in the
  orthonormal transform domain: estimated on a column sample first, then exactly, to the resolutions
  of ``KG_TOLERANCES``;
* :class:`ByteBudget` (``target_bpvf``): every fragment gets the bytes of its frames' share of what the
  side information leaves, and takes the finest step that fits (bisection, :func:`boundary_quality`).

Steps are searched in *quality* ``q`` (``step = diag * 2**-q``, ``diag`` the fragment's bbox diagonal).
The functions here take a fragment coder (``fragment_coder.FragmentCoder``: ``diag``, ``den``, ``T``,
``stride``, ``k1``, ``leakage``, ``estimate_error2``, ``exact_error2``, ``size``, ``choose_klt``) and
return numbers; they code nothing themselves.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from ..errors import ParameterError
from .bitstream import TEMPORAL_KLT
from .options import DEFAULT_QUALITY, RateTarget

#: Quality (``log2(diag / step)``) resolution of the KG step searches: the step of the first search
#: (all KLT columns, where the columns are chosen), of the estimate, and of the exact boundary.
KG_TOLERANCES = (1 / 8, 1 / 128, 1 / 512)
#: Error budgets are this much below the KG target, and a decoded fragment may exceed its budget by
#: ``ROUNDING_TOLERANCE`` (float rounding between the transform-domain measure and the decoder), so the
#: file stays within the target.
BUDGET_MARGIN = 1e-7
ROUNDING_TOLERANCE = 1e-9
#: Global rate control: each fragment's squared error is measured at steps ``2**d`` times the step of
#: its own KG target, ``d`` in this grid (a common step of the file lies within their range).
CURVE_GRID = tuple(np.arange(-1.5, 1.51, 0.5))
#: Global rate control under a per-frame bound: rounds of exact measures of the fragments the bound
#: limits (each round: those the common step of the last one makes limited).
FRAME_LIMIT_ROUNDS = 2
#: Per-frame corrections (format version 5): a fragment with frames over the bound is tried coarser by up
#: to this many octaves of step (the error its corrections remove given back), at this many qualities.
CORRECTION_COARSER = 2.0
CORRECTION_TRIALS = 3
#: ... and the global pass limits a fragment's step for the bound only when more than this share of its
#: frames would be over it at the common step (the others are left to corrections).
CORRECTED_SHARE = 0.1
#: Quality range the searches stay in.
QUALITY_LIMITS = (0.0, 40.0)
#: Range of the KG-target scale of a shapes trial's pilot (``KGTarget.for_pilot``).
PILOT_DIFFICULTY = (0.5, 2.0)


# ---------------------------------------------------------------------------------------------------
# the searches
# ---------------------------------------------------------------------------------------------------


def boundary_quality(ok, q0: float, ok_above: bool, log: list, *, lo=0.0, hi=40.0, iters=8, d0=2.0):
    """The quality ``q`` on the ok side of a monotone predicate's boundary closest to it (bisection).

    ``ok_above``: ``ok(q)`` holds for every q above the boundary (KG target) -- else below it (rate
    target). Walks from ``q0`` in steps of ``d0`` until both sides are known, then ``iters``
    bisections; every evaluation is appended to ``log`` as ``[q, ok]``. Returns None if never ok.
    """
    d = d0 if ok_above else -d0  # direction towards "ok"
    q = q0
    first = ok(q)
    log.append([q, first])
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


def _next_quality(pts: list, good, bad, bracketed: int, tol: float, lo: float, hi: float) -> float | None:
    """The next quality :func:`lowest_quality` evaluates (None: at the end of the range)."""
    slope0 = -2.0 * np.log(2.0)
    if good is not None and bad is not None:
        w = good[0] - bad[0]
        if w <= 2 * tol or bracketed > 3:
            return 0.5 * (good[0] + bad[0])
        r = bad[0] + w * bad[1] / (bad[1] - good[1]) if np.isfinite(good[1]) else good[0] - tol
        q = r + 0.5 * tol if good[0] - r > r - bad[0] else r - 0.5 * tol
        return min(max(q, bad[0] + 0.25 * tol), good[0] - 0.25 * tol)
    p = good if good is not None else bad
    s = slope0
    if len(pts) >= 2 and pts[-1][0] != pts[-2][0] and all(np.isfinite(v) for _, v in pts[-2:]):
        est = (pts[-1][1] - pts[-2][1]) / (pts[-1][0] - pts[-2][0])
        if est < 0:
            s = min(max(est, 4 * slope0), slope0 / 64)  # flat: nearly everything in the zero bin
    r = p[0] - p[1] / s if np.isfinite(p[1]) else p[0] - 4.0
    same = 0
    while same < len(pts) and (pts[-1 - same][1] <= 0) == (bad is None):
        same += 1
    move = min(tol * 4.0 ** (same - 1), 4.0)
    if bad is None:  # only ok points: look for a non-ok one below
        q = max(min(r - 0.5 * tol, p[0] - move), p[0] - 4.0, lo)
    else:
        q = min(max(r + 0.5 * tol, p[0] + move), p[0] + 4.0, hi)
    return None if q == p[0] else q


def lowest_quality(g, q0: float, tol: float, log: list, *, lo=0.0, hi=40.0, max_evals=32) -> float | None:
    """The smallest quality ``q`` (to ``tol``) with ``g(q) <= 0``, for ``g`` decreasing in ``q``.

    ``g`` is the log of error over its budget (about ``-2 ln 2`` per unit of ``q`` at fine steps): a
    secant (regula falsi) search in ``q`` that aims just beside the estimated root, so it usually ends
    in two or three evaluations once near it. Until both sides are known, every further evaluation on
    the same side moves at least 4 times farther (a flat error -- everything in the zero bin -- still
    brackets quickly); once bracketed, bisection after 3 secant steps. Every evaluation is appended to
    ``log`` as ``[q, ok]``. Returns the ok ``q`` closest to a non-ok one within ``tol`` (or the best ok
    one after ``max_evals``), None if no ok ``q`` was found in ``[lo, hi]``.
    """
    good = bad = None  # (q, g) closest to the boundary on each side
    pts: list = []

    def ev(q):
        nonlocal good, bad
        v = float(g(q))
        log.append([float(q), v <= 0])
        pts.append((q, v))
        if v <= 0:
            if good is None or q < good[0]:
                good = (q, v)
            if bad is not None and bad[0] >= q:  # not monotone: forget the contradicted side
                bad = None
        else:
            if bad is None or q > bad[0]:
                bad = (q, v)
            if good is not None and good[0] <= q:
                good = None

    ev(float(q0))
    bracketed = 0
    while True:
        if good is not None and bad is not None and good[0] - bad[0] <= tol:
            return good[0]
        if len(pts) >= max_evals:
            return None if good is None else good[0]
        if good is not None and bad is not None:
            bracketed += 1
        q = _next_quality(pts, good, bad, bracketed, tol, lo, hi)
        if q is None:
            return None if good is None else good[0]
        ev(q)


def lowest_grid_quality(
    g, q0: float, tol: float, log: list, *, lo=0.0, hi=40.0, max_evals=32
) -> float | None:
    """:func:`lowest_quality` ended on the grid of multiples of ``tol``: the smallest grid ``q`` above
    the highest failing point found with ``g(q) <= 0``. The secant search stops anywhere within ``tol``
    of the boundary, where it stops depending on its path, so on every rounding of the inputs' floats
    (a 1e-12 change of the input moved a shapes' step by 0.7/1024 octave); the grid point above the
    boundary does not (1-2 more evaluations of ``g``). Same arguments and result as
    :func:`lowest_quality`."""
    q = lowest_quality(g, q0, tol, log, lo=lo, hi=hi, max_evals=max_evals)
    if q is None:
        return None
    below = [p for p, ok in log if not ok and p < q]
    floor = max(below) if below else lo
    m = int(np.floor(floor / tol)) + 1
    while m * tol < q:  # grid points between the failing and the passing point, ascending
        t = m * tol
        v = float(g(t))
        log.append([t, v <= 0])
        if v <= 0:
            return t
        m += 1
    t = m * tol  # the grid point at or above q
    if t > hi:
        return q
    v = float(g(t))
    log.append([t, v <= 0])
    return t if v <= 0 else q


def kg_ratio(e2: float, goal2: float) -> float:
    """``log(e2 / goal2)`` (-inf for no error): the function the KG searches find the root of."""
    return float(np.log(e2 / goal2)) if e2 > 0 else -np.inf


def _extended(xs, ys, x: float) -> float:
    """A curve sampled at ``xs`` (increasing) interpolated linearly at ``x``, extended by its end slopes."""
    xs, ys = np.asarray(xs), np.asarray(ys)
    if x <= xs[0]:
        return float(ys[0] + (x - xs[0]) * (ys[1] - ys[0]) / (xs[1] - xs[0]))
    if x >= xs[-1]:
        return float(ys[-1] + (x - xs[-1]) * (ys[-1] - ys[-2]) / (xs[-1] - xs[-2]))
    return float(np.interp(x, xs, ys))


def frame_limit(c: dict) -> float:
    """:func:`estimated_frame_limit`, or the exact one where the first pass measured it
    (``c["limit_exact"]``, :meth:`KGTarget.limit_point`)."""
    exact = c.get("limit_exact")
    return estimated_frame_limit(c) if exact is None else exact["log_step"]


def _curve_log_err2(c: dict, x: float) -> float:
    """A fragment's log squared error at log2 step ``x`` from its curve: :func:`_extended` within the
    grid and, where the curve holds its coarsest step (``log_max``, quality ``QUALITY_LIMITS[0]``, and
    ``log_err2_max`` there), interpolated between the grid's end and it beyond the grid and constant
    past it -- no step of the search is coarser, and an error that levels off (everything in the zero
    bin: a fragment the shapes rebuild) is not extended by the grid's end slope above what it reaches."""
    xs, ys = c["log_steps"], c["log_err2"]
    x_max = c.get("log_max")
    if x_max is not None:
        x = min(x, x_max)
        if x > xs[-1]:
            return float(np.interp(x, [xs[-1], x_max], [ys[-1], c["log_err2_max"]]))
    return _extended(xs, ys, x)


def _curve_error2(c: dict, x: float) -> float:
    """A fragment's squared error at log2 step ``x`` from its curve (:func:`_curve_log_err2`); scaled
    to the exact error at its exact frame limit where the first pass measured it."""
    e2 = float(np.exp(_curve_log_err2(c, x)))
    exact = c.get("limit_exact")
    if exact is not None:
        at_limit = float(np.exp(_curve_log_err2(c, exact["log_step"])))
        e2 *= exact["err2"] / at_limit if at_limit > 0 else 1.0
    return e2


def frame_limited(curves: list[dict], s_star: float) -> list[int]:
    """The fragments whose per-frame bound makes them finer than the common step ``s_star`` and whose
    limit is still an estimate: those the first pass measures exactly (:meth:`KGTarget.limit_point`)."""
    x = np.log2(s_star)
    return [i for i, c in enumerate(curves)
            if c["den"] > 0 and c.get("limit_exact") is None and estimated_frame_limit(c) < x]


def estimated_frame_limit(c: dict) -> float:
    """The largest log2 step at which a fragment's worst frame is within the per-frame bound, from its
    curve's ``log_frame`` (log of the worst frame's error over its budget at ``log_steps``; +inf: the
    bound never binds, no curve or none within the grid and flat beyond it)."""
    ys = c.get("log_frame")
    if not ys:
        return np.inf
    xs = c["log_steps"]
    if ys[0] > 0:  # finer than the grid
        slope = (ys[1] - ys[0]) / (xs[1] - xs[0])
        return xs[0] - ys[0] / slope if slope > 0 else xs[0] - 4.0
    k = next((i for i, y in enumerate(ys) if y > 0), None)
    if k is None:  # within the bound over the whole grid: beyond it by the end slope
        slope = (ys[-1] - ys[-2]) / (xs[-1] - xs[-2])
        return xs[-1] - ys[-1] / slope if slope > 0 else np.inf
    return xs[k - 1] + (xs[k] - xs[k - 1]) * (0.0 - ys[k - 1]) / (ys[k] - ys[k - 1])


def common_step_budgets(curves: list[dict], target: float) -> tuple[float, list[float | None]]:
    """The common step ``s*`` at which the fragments' squared errors add up to the KG target over the
    whole file, and each fragment's error at ``s*`` (its budget; None for degenerate fragments).

    ``curves``: :meth:`KGTarget.error_curve` of every fragment, each interpolated linearly in
    (log2 step, log error) and extended by its end slopes. A fragment whose curve holds ``log_frame``
    (a per-frame bound) and whose worst frame is over the bound at ``s*`` takes its own finer step,
    the largest within the bound (:func:`frame_limit`), and the common step of the others grows until
    the errors add up to the target again: the bound is met where it binds and the file stays at the
    target. Without such a fragment the result is the plain common step's, bit for bit.
    """
    den = sum(c["den"] for c in curves)
    goal = (target / 100.0) ** 2 * den * (1.0 - BUDGET_MARGIN)
    live = [c for c in curves if c["den"] > 0]

    at = _curve_error2
    lo = min(c["log_steps"][0] for c in live)
    hi = max(c["log_steps"][-1] for c in live)
    top = max(c.get("log_max", -np.inf) for c in live)
    if top > hi and sum(at(c, hi) for c in live) <= goal:  # the errors level off past the grids
        lo, hi = hi, top
        if sum(at(c, hi) for c in live) <= goal:  # every fragment at its coarsest step within the target
            lo = hi
    for _ in range(60):  # total error grows with the step: bisection in log2(step)
        mid = 0.5 * (lo + hi)
        if sum(at(c, mid) for c in live) <= goal:
            lo = mid
        else:
            hi = mid
    limits = {id(c): frame_limit(c) for c in live}
    if all(limit >= lo for limit in limits.values()):
        return 2.0**lo, [at(c, lo) if c["den"] > 0 else None for c in curves]

    def own(c, x):  # a fragment's log2 step at common step x
        return min(x, limits[id(c)])

    lo = min(min(c["log_steps"][0] for c in live), min(limits.values()))
    hi = max(max(c["log_steps"][-1] for c in live), max(v for v in limits.values() if np.isfinite(v)) + 4.0)
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if sum(at(c, own(c, mid)) for c in live) <= goal:
            lo = mid
        else:
            hi = mid
    return 2.0**lo, [at(c, own(c, lo)) if c["den"] > 0 else None for c in curves]


# ---------------------------------------------------------------------------------------------------
# the fragment rates: what each kind decides
# ---------------------------------------------------------------------------------------------------


class FragmentRate:
    """What the rate control of every fragment aims at; each kind overrides what it decides differently.

    The defaults are those of a fixed quality constraint: the check decode always accepts, the shapes
    choice scores a pilot by bytes, no first pass.
    """

    def fragment_step(self, fc, log: dict, budget2: float | None = None) -> float:
        """The step fragment coder ``fc`` takes (its KLT columns chosen), the search logged in ``log``."""
        raise NotImplementedError

    def within(self, err2: float, den: float, budget2: float | None) -> bool:
        """Whether a decoded fragment with squared error ``err2`` (KG denominator ``den``) is accepted."""
        return True

    def finer_step(self, fc, step: float, budget2: float, log: dict) -> float | None:
        """A step finer than ``step`` within ``budget2``, searched from ``step`` (None: search again
        with :meth:`fragment_step`)."""
        return None

    def frames_within(self, err2_frames: np.ndarray, den_frames: np.ndarray) -> bool:
        """Whether a decoded fragment's frames (squared errors and KG denominators, ``(T,)`` each)
        are accepted: a per-frame bound's check."""
        return True

    def fitted(self, outside_bytes: int, n_frames: int, n_original: int) -> FragmentRate:
        """This rate once the bytes outside the fragments (sections, table, trailer) are known."""
        return self

    def with_shapes(self, shapes_bytes: int, n_frames: int) -> FragmentRate | None:
        """The rate a fragment is coded with beside a SHAPES section of ``shapes_bytes`` (None: no room)."""
        return self

    def pilot_score(self, rep: dict, shapes_bytes: int, n_fragments: int) -> float:
        """How good the shapes choice's pilot fragment (report ``rep``) came out, smaller is better:
        with a quality constraint, its bytes plus its share of the shapes'."""
        return shapes_bytes / n_fragments + rep["bytes"]

    def leaves_room(self, side_bytes: int, n_frames: int) -> bool:
        """Whether a pilot of ``n_frames`` whose side information takes ``side_bytes`` leaves the other
        fragments enough."""
        return True

    def for_pilot(self, difficulty: float) -> FragmentRate:
        """The rate a shapes trial codes its pilot with, the pilot's KG with the shapes alone being
        ``difficulty`` times the samples' (a KG target scales by it; the others are unchanged)."""
        return self

    def shapes_goal_kg(self, pilot_kg: float) -> float:
        """The KG the shapes alone should rebuild the sampled frames at."""
        return pilot_kg

    def measures_first(self, scope: str) -> bool:
        """Whether a first pass over the fragments (error curves) sets their budgets."""
        return False

    def corrects(self) -> bool:
        """Whether frames over a per-frame bound get their own correction (format version 5)."""
        return False


@dataclass(frozen=True)
class FixedStep(FragmentRate):
    """Every fragment at quantization step ``step`` (coordinate units of the transform domain)."""

    step: float

    def fragment_step(self, fc, log: dict, budget2: float | None = None) -> float:
        fc.choose_klt(self.step, log)
        return float(self.step)


@dataclass(frozen=True)
class KGTarget(FragmentRate):
    """The decoded file (or every fragment) at KG error <= ``percent`` over the input's vertices, and
    (``frame_percent`` not None) every decoded frame at its own KG <= ``frame_percent``."""

    percent: float
    frame_percent: float | None = None
    corrections: bool = False  # frames over the bound may get their own correction (format version 5)

    def corrects(self) -> bool:
        return self.corrections and self.frame_percent is not None

    def budget2(self, den: float) -> float:
        """A fragment's own budget of squared error (``rate_scope="fragment"``, no global pass)."""
        return (self.percent / 100.0) ** 2 * den * (1.0 - BUDGET_MARGIN)

    def fragment_step(self, fc, log: dict, budget2: float | None = None) -> float:
        """The largest step within the budget (the global pass's, else the fragment's own): the step
        with every KLT column (estimated), the columns chosen there, then the boundary with them:
        estimated, then measured exactly from there."""
        budget2 = self.budget2(fc.den) if budget2 is None else budget2
        evals = log.setdefault("kg_evaluations", [])
        if fc.den <= 0:  # every frame a single point: code finely
            step = fc.diag * 2.0**-30
            fc.choose_klt(step, log)
            return step
        # a budget from the global pass may equal an error measured otherwise to the last bits (a
        # fragment the shapes rebuild: every value in the zero bin): within the check's tolerance is ok
        goal2 = budget2 * (1.0 + ROUNDING_TOLERANCE)

        def ratio(measure, k1=None, leak=None):
            def g(q):
                e2 = measure(fc.diag * 2.0**-q, k1, leak)
                exact = measure in (fc.exact_error2, fc.corrected_error2)
                evals.append([q, 100.0 * np.sqrt(e2 / fc.den), exact])
                return kg_ratio(e2, goal2)

            return g

        tol_cols, tol_est, tol_exact = KG_TOLERANCES
        steps = log.setdefault("kg_steps", [])
        # within the budget at the coarsest step already (estimated: a fragment the shapes rebuild, its
        # error levelled off): the searches start there, not a walk of a dozen evaluations up to it
        q0 = QUALITY_LIMITS[0] if ratio(fc.estimate_error2)(QUALITY_LIMITS[0]) <= 0 else DEFAULT_QUALITY
        q = lowest_quality(ratio(fc.estimate_error2), q0, tol_cols, steps)
        if q is not None:
            fc.choose_klt(fc.diag * 2.0**-q, log)
            if fc.stride > 1:
                q = lowest_quality(ratio(fc.estimate_error2, fc.k1, fc.leakage), q, tol_est, steps) or q
            q_est = q
            exact = fc.exact_error2
            q = lowest_quality(ratio(exact, fc.k1, fc.leakage), q, tol_exact, steps)
            if q is None and self.frame_percent is not None and fc.klt_state()[2] is not None:
                # a budget the first pass measured under the per-frame bound (its rows capped at a finer
                # step, limit_point) may lie below what this step's rows cap leaves: no cap, then
                k1, leak, _ = fc.klt_state()
                fc.set_klt_state((k1, leak, None))
                q = lowest_quality(ratio(exact, fc.k1, fc.leakage), q_est, tol_exact, steps)
        if q is None:
            raise ParameterError(
                f"fragment {fc.index}: target KG {self.percent} cannot be reached even at the finest step"
            )
        if self.corrects():
            q = self.refined_or_corrected(fc, q, log, lambda q0: lowest_quality(
                ratio(fc.corrected_error2, fc.k1, fc.leakage), q0, KG_TOLERANCES[1], steps,
                lo=max(q0 - CORRECTION_COARSER, QUALITY_LIMITS[0]), hi=q0))
        elif self.frame_percent is not None:
            q = self.frame_bounded(fc, q, log, lambda q0: lowest_quality(
                ratio(fc.exact_error2, fc.k1, fc.leakage), q0, tol_exact, steps))
        # the search's coarse end with an error well under the goal (< 90 % of it): the target is out
        # of reach -- no step makes the file smaller, and the report says what was reached
        at_end = [kg for qq, kg, exact in evals if qq <= 0.0 and exact]
        goal_kg = 100.0 * np.sqrt(goal2 / fc.den)
        log["coarsest"] = bool(q <= 0.0 and at_end and at_end[-1] < 0.9 * goal_kg)
        return fc.diag * 2.0**-q

    def finer_step(self, fc, step: float, budget2: float, log: dict) -> float | None:
        """The largest step at most ``step`` whose exact error (the KLT choices in force kept) is within
        ``budget2``: a check's retry when the decoded error of a fragment coded at ``step`` is a little
        over its budget, searched from ``step`` only, not chosen again from the coarsest step (which
        chose the columns: on cow's 204-frame block with motion, 3.1 of its 9 CPU-s). None where the
        per-frame bound is in force (its search weighs the columns again) or no such step is found."""
        if self.frame_percent is not None or fc.den <= 0:
            return None
        goal2 = budget2 * (1.0 + ROUNDING_TOLERANCE)
        evals = log.setdefault("kg_evaluations", [])
        q_now = float(np.log2(fc.diag / step))

        def g(q):
            e2 = fc.exact_error2(fc.diag * 2.0**-q, fc.k1, fc.leakage)
            evals.append([q, 100.0 * np.sqrt(e2 / fc.den), True])
            return kg_ratio(e2, goal2)

        q = lowest_quality(g, q_now, KG_TOLERANCES[2], log.setdefault("kg_steps", []),
                           lo=q_now, hi=QUALITY_LIMITS[1])
        return None if q is None else fc.diag * 2.0**-q

    def frame_budgets2(self, den_frames: np.ndarray) -> np.ndarray:
        """Every frame's budget of squared error ``(T,)`` under the per-frame bound (frames that are
        a single point, ``den_frames == 0``, have none: their KG is 0 or infinite)."""
        return (self.frame_percent / 100.0) ** 2 * np.asarray(den_frames) * (1.0 - BUDGET_MARGIN)

    def frame_bounded(self, fc, q: float, log: dict, search) -> float:
        """The quality of ``fc`` within the budget (``q``, found by ``search(q0)``, the exact budget
        search with the KLT columns in force) and the per-frame bound: :meth:`frame_quality` with the
        columns chosen by size and, when the bound makes that finer, with every column (the columns
        left out move the error to a few frames, often a fragment's first and last: the DCT
        complement) -- the smaller record wins."""
        q_a = self.frame_quality(fc, q, log)
        if q_a == q or fc.tid != TEMPORAL_KLT or not fc.ctx.klt_search or fc.k1 >= fc.T:
            return q_a
        step_a = fc.diag * 2.0**-q_a
        size_a = fc.size(step_a, fc.k1, fc.leakage)
        chosen = fc.klt_state()
        sub: dict = {}
        fc.all_klt_columns(fc.diag * 2.0**-q, sub)
        q_b = search(q)
        if q_b is not None:
            q_b = self.frame_quality(fc, q_b, sub)
            size_b = fc.size(fc.diag * 2.0**-q_b, fc.k1, fc.leakage)
            log["frame_bound_columns"] = {"chosen": [chosen[0], size_a], "all": [fc.T, size_b]}
            if size_b < size_a:
                return q_b
        fc.set_klt_state(chosen)
        return q_a

    def refined_or_corrected(self, fc, q: float, log: dict, coarsest) -> float:
        """The per-frame bound with corrections (format version 5), a choice by bytes between: the
        record at quality ``q`` (the budget met) with its frames over the bound corrected; the same
        record coarser, down to where the error with those corrections fills the budget again
        (``coarsest(q)``: the error the corrections remove given back), at ``CORRECTION_TRIALS``
        qualities in between; and the fragment refined until no frame needs a correction
        (:meth:`frame_quality`). Logged as ``log["frame_fix"]``: ``[quality, bytes, corrected frames]``
        of every candidate tried."""
        state = fc.klt_state()

        def corrected(qq):
            step = fc.diag * 2.0**-qq
            rec, info = fc.record(fc.quantize(step, fc.k1, fc.leakage), step)
            return [float(qq), len(rec), len(info.get("corrected", {}))]

        first = corrected(q)
        if not first[2]:
            return q
        tried = [first]
        q_c = coarsest(q)
        if q_c is not None and q_c < q:
            tried += [corrected(qq) for qq in np.linspace(q_c, q, CORRECTION_TRIALS + 1)[:-1]]
        best = min(tried, key=lambda c: c[1])
        sub: dict = {}
        try:
            q_r = self.frame_quality(fc, q, sub)
        except ParameterError:
            q_r = None
        choice = {"corrected": tried}
        if q_r is not None:
            size_r = fc.size(fc.diag * 2.0**-q_r, fc.k1, fc.leakage)
            choice["refined"] = [float(q_r), size_r, 0]
            if size_r < best[1]:
                log["frame_fix"] = {**choice, "chosen": "refined"}
                log["frame_bound"] = sub.get("frame_bound")
                return q_r
        fc.set_klt_state(state)
        log["frame_fix"] = {**choice, "chosen": best[0]}
        return best[0]

    def frame_quality(self, fc, q: float, log: dict) -> float:
        """``q`` if every decoded frame of ``fc`` at quality ``q`` is within the per-frame bound, else
        the smallest finer quality where they are (exact measure, :meth:`FragmentCoder.frame_error2`,
        to the last of ``KG_TOLERANCES``); logged as ``log["frame_bound"]``."""
        bound2 = self.frame_budgets2(fc.den_frames)
        live = bound2 > 0
        evals = log.setdefault("frame_evaluations", [])

        def g(qq, recap=True):
            step = fc.diag * 2.0**-qq
            if recap:  # the rows cap of the finer step (else it floors the error of some frames)
                fc.recap_rows(step, {})
            e2 = fc.frame_error2(fc.quantize(step, fc.k1, fc.leakage), step)[live]
            worst = int(np.argmax(e2 / bound2[live]))
            ratio = kg_ratio(float(e2[worst]), float(bound2[live][worst]) * (1.0 + ROUNDING_TOLERANCE))
            evals.append([qq, int(np.flatnonzero(live)[worst]), ratio])
            return ratio

        if not live.any() or g(q, recap=False) <= 0:  # the budget's step as it is: the same record
            return q
        q_frames = lowest_quality(g, q, KG_TOLERANCES[2], log.setdefault("frame_steps", []), lo=q)
        if q_frames is not None:
            fc.recap_rows(fc.diag * 2.0**-q_frames, log)
        else:
            raise ParameterError(
                f"fragment {fc.index}: per-frame KG {self.frame_percent} cannot be reached even at the "
                "finest step"
            )
        log["frame_bound"] = {"quality": q, "refined": q_frames}
        return q_frames

    def within(self, err2: float, den: float, budget2: float | None) -> bool:
        budget2 = self.budget2(den) if budget2 is None else budget2
        return den <= 0 or err2 <= budget2 * (1.0 + ROUNDING_TOLERANCE)

    def frames_within(self, err2_frames: np.ndarray, den_frames: np.ndarray) -> bool:
        if self.frame_percent is None:
            return True
        bound2 = self.frame_budgets2(den_frames)
        live = bound2 > 0
        return bool(np.all(err2_frames[live] <= bound2[live] * (1.0 + ROUNDING_TOLERANCE)))

    def shapes_goal_kg(self, pilot_kg: float) -> float:
        return self.percent

    def for_pilot(self, difficulty: float) -> KGTarget:
        """The global rate control leaves a fragment the error it has at the common step, not the
        target: the pilot of a shapes trial gets the target times its ``difficulty`` (clipped to
        ``PILOT_DIFFICULTY``), so shapes that alone meet the target over the samples leave it no
        residual to code, as they leave none to the file."""
        lo, hi = PILOT_DIFFICULTY
        scale = float(np.clip(difficulty, lo, hi))
        frame = None if self.frame_percent is None else self.frame_percent * scale
        return dataclasses.replace(self, percent=self.percent * scale, frame_percent=frame)

    def measures_first(self, scope: str) -> bool:
        return scope == "global"

    def limit_point(self, fc, budget2: float) -> dict:
        """The first pass's exact measure of a fragment the per-frame bound limits: its step as the
        second pass will search it from ``budget2`` (the error at its estimated limit) and its exact
        squared error there, ``{"log_step", "err2"}``; the coder's KLT choices are reset after."""
        state = fc.klt_state()
        step = self.fragment_step(fc, {}, budget2)
        err2 = fc.exact_error2(step, fc.k1, fc.leakage)
        fc.set_klt_state(state)
        return {"log_step": float(np.log2(step)), "err2": float(err2)}

    def error_curve(self, fc) -> dict:
        """Pass 1 of the global rate control: the fragment's squared error (transform domain, all KLT
        columns, estimated) at ``CURVE_GRID`` around the step of its own KG target, exactly at the
        coarsest step of the searches (``QUALITY_LIMITS[0]``), and its KG denominator: ``{"den",
        "log_steps", "log_err2", "log_max", "log_err2_max"}``."""
        if fc.den <= 0:
            return {"den": 0.0, "log_steps": [], "log_err2": []}
        target2 = (self.percent / 100.0) ** 2 * fc.den

        def g(x):
            return kg_ratio(fc.estimate_error2(fc.diag * 2.0**-x), target2)

        q = lowest_quality(g, DEFAULT_QUALITY, KG_TOLERANCES[0], [])
        if q is None:
            raise ParameterError(
                f"fragment {fc.index}: target KG {self.percent} cannot be reached even at the finest step"
            )
        ls = np.log2(fc.diag) - q + np.asarray(CURVE_GRID)
        e2 = [fc.estimate_error2(2.0**x) for x in ls]
        curve = {"den": fc.den, "log_steps": ls.tolist(), "log_err2": np.log(np.maximum(e2, 1e-300)).tolist()}
        # and, measured exactly, at the coarsest step the searches take: where the error levels off
        # beyond the grid (a fragment the shapes rebuild), what the second pass reaches there
        x_max = float(np.log2(fc.diag) - QUALITY_LIMITS[0])
        curve["log_max"] = x_max
        curve["log_err2_max"] = float(np.log(max(fc.exact_error2(2.0**x_max), 1e-300)))
        if self.frame_percent is not None:  # and the worst frame's error over its bound at each step
            bound2 = self.frame_budgets2(fc.den_frames)
            live = bound2 > 0
            if live.any():
                # with corrections, the frame at the CORRECTED_SHARE quantile: a few frames over the bound
                # are corrected, a fragment most of whose frames are over is refined (its own step)
                share = 1.0 - CORRECTED_SHARE if self.corrects() else 1.0
                worst = [float(np.quantile(fc.estimate_frame_error2(2.0**x)[live] / bound2[live], share))
                         for x in ls]
                curve["log_frame"] = np.log(np.maximum(worst, 1e-300)).tolist()
        return curve


@dataclass(frozen=True)
class ByteBudget(FragmentRate):
    """The whole file at most ``bpvf`` bits per vertex per frame: every fragment ``per_frame`` bytes per
    frame of its record (known once the side information is, :meth:`fitted`)."""

    bpvf: float
    per_frame: float = 0.0

    def fragment_step(self, fc, log: dict, budget2: float | None = None) -> float:
        """The finest step whose record fits ``floor(per_frame * T)`` bytes (the KLT columns chosen at
        the default quality)."""
        budget = int(np.floor(self.per_frame * fc.T))
        fc.choose_klt(fc.diag * 2.0**-DEFAULT_QUALITY, log)
        evals = log.setdefault("size_evaluations", [])

        def fits(q):
            n = fc.size(fc.diag * 2.0**-q, fc.k1, fc.leakage)
            evals.append([q, n])
            return n <= budget

        q = boundary_quality(fits, DEFAULT_QUALITY, False, log.setdefault("size_steps", []), iters=6)
        if q is None:
            raise ParameterError(
                f"fragment {fc.index} (frames {fc.first}..{fc.first + fc.T - 1}): {budget} bytes cannot hold "
                "it even at the coarsest step"
            )
        return fc.diag * 2.0**-q

    def fitted(self, outside_bytes: int, n_frames: int, n_original: int) -> ByteBudget:
        per_frame = (self.bpvf * n_frames * n_original / 8.0 - outside_bytes) / n_frames
        if per_frame <= 0:
            raise ParameterError(
                f"target {self.bpvf} bpvf cannot be reached: the side information alone (connectivity, "
                f"labels, names, cleaning map, fragment table: {outside_bytes} bytes) is "
                f"{8.0 * outside_bytes / (n_frames * n_original):.3f} bpvf"
            )
        return ByteBudget(self.bpvf, per_frame)

    def with_shapes(self, shapes_bytes: int, n_frames: int) -> ByteBudget | None:
        # the directory grows by one entry (12 bytes), the section varint-free: exact
        per_frame = self.per_frame - (shapes_bytes + 12) / n_frames
        return ByteBudget(self.bpvf, per_frame) if per_frame > 0 else None

    def pilot_score(self, rep: dict, shapes_bytes: int, n_fragments: int) -> float:
        """The pilot's squared error at its budget."""
        return rep["err2"]

    def leaves_room(self, side_bytes: int, n_frames: int) -> bool:
        """Not when the side information takes more than half the budget."""
        return side_bytes <= 0.5 * self.per_frame * n_frames


def fragment_rate(
    target: RateTarget, diagonal: float | None = None, frame_bound: float | None = None,
    corrections: bool = False,
) -> FragmentRate:
    """The fragment rate of a file's rate target (``diagonal``: the bbox diagonal of every frame, for
    ``quality``; ``frame_bound``: a KG target's per-frame bound, ``EncodeOptions.frame_bound_for``); a
    :class:`ByteBudget` still has to be :meth:`~FragmentRate.fitted`."""
    if target.kind == "quality":
        return FixedStep(max(float(diagonal), 1e-300) * 2.0**-target.value)
    if target.kind == "step":
        return FixedStep(target.value)
    if target.kind == "target_kg":
        return KGTarget(target.value, frame_bound, bool(corrections and frame_bound is not None))
    return ByteBudget(target.value)
