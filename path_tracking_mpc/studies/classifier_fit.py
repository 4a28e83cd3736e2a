"""The whole classifier from calibrate's points (issue 20, part 3): which variables, their
direction, L1/L2, weights and hysteresis, on plain arrays (no runs here; ``ptmpc calibrate``
makes the points and checks the candidates in closed loop, :mod:`.calibrate`).

A point is one classifier update (Tb = 0.2 s) of a beta run: the RMS of every variable of
:data:`~path_tracking_mpc.classifier.VARIABLES` and each mode's RMS lateral deviation over the
same stations (:func:`~path_tracking_mpc.studies.calibrate.window_points`); a lap is the points of
one (a_y level, path) pair of runs, in order.

1. **Terms** (:func:`derive_terms`): for every variable, both directions and both readings of
   Fig. 7 (:data:`READINGS`), the segments of :func:`~.calibrate.segment_win_rates` and the limits
   of :func:`~.calibrate.derive_limits`. Direction -1 reads the segments from the top down (a high
   value means y2); its L1/L2 are mirrored so that ``1 - mu`` of Fig. 8 is 1 (transient, y3) below
   L1 and 0 above L2. A (variable, direction, reading) whose segments show the trend is a term.
2. **Score** (:func:`proxy_score`): a classifier (terms and weights, threshold, hysteresis) gives
   alpha of Fig. 9 at every point (:func:`alphas`, the same trapezoids as the classifier) and the
   switch flags in order (:func:`~path_tracking_mpc.classifier.switch_decision`). Each lap's
   stitched RMS e takes beta's e where the flag is 0 and beta_ss's where it is 1; its ratio to
   min(beta, beta_ss) over the lap is what the issue's targets measure. The score is the mean ratio
   over laps (lower is better). It is open loop: the beta_ss window carries the beta_ss run's
   history, which the switched controller does not have, so the ranking only chooses which
   classifiers are worth a closed-loop run.
3. **Search** (:func:`search`): each term alone (weight 1), then the best one with each other term
   at weights :data:`PAIR_WEIGHTS`, each at hysteresis :data:`HYSTERESIS_CHOICES`; the ``top``
   best distinct classifiers go to the closed loop.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any, Mapping, Sequence

import numpy as np

from ..classifier import PAPER_VARIABLES, VARIABLES, gated_alpha, switch_decision


# --- Fig. 7: segments and the criterion (calibrate's steps 4 and 5) ------------------------------


def segment_win_rates(values: np.ndarray, e_beta: np.ndarray, e_beta_ss: np.ndarray, segments: int,
                      tie_tolerance: float, range_quantile: float = 1.0,
                      edges: Sequence[float] | None = None) -> dict:
    """Per segment of [0, upper], upper the ``range_quantile`` quantile of ``values`` (1: the max,
    as the paper; values above it count in the last segment): the points y2 (beta) and y3
    (beta_ss) track better in (lower RMS e by more than ``tie_tolerance``), the ties, and y3's win
    rate among decided points (None where none is decided). Given ``edges`` (increasing), the
    segments are those instead (``segments`` and ``range_quantile`` are then unused; values
    beyond the last edge count in the last segment, below the first in the first)."""
    values = np.asarray(values, dtype=float)
    diff = np.asarray(e_beta, dtype=float) - np.asarray(e_beta_ss, dtype=float)   # > 0: y3 better
    if edges is not None:
        edges = np.asarray(edges, dtype=float)
        segments = len(edges) - 1
    else:
        upper = float(np.quantile(values, range_quantile)) if values.size else 0.0
        edges = np.linspace(0.0, upper if upper > 0.0 else 1.0, segments + 1)
    idx = np.clip(np.searchsorted(edges, values, side="right") - 1, 0, segments - 1)
    y3 = np.bincount(idx[diff > tie_tolerance], minlength=segments)
    y2 = np.bincount(idx[diff < -tie_tolerance], minlength=segments)
    ties = np.bincount(idx[np.abs(diff) <= tie_tolerance], minlength=segments)
    decided = y2 + y3
    with np.errstate(invalid="ignore", divide="ignore"):
        rate = np.where(decided > 0, y3 / np.maximum(decided, 1), np.nan)
    return {"edges": edges.tolist(), "max": float(values.max()) if values.size else 0.0,
            "y2_wins": y2.tolist(), "y3_wins": y3.tolist(), "ties": ties.tolist(),
            "y3_win_rate": [None if not np.isfinite(r) else float(r) for r in rate]}


def derive_limits(edges: Sequence[float], y3_win_rate: Sequence[float | None], decided: Sequence[int],
                  min_points: int, steady_share: float, transient_share: float) -> dict:
    """The paper's reading of Fig. 7 (module docstring, step 5) on one variable's segments:
    ``{"status", "L1", "L2", "steady_segments", "transient_from", "reason"}``; status is
    ``calibrated`` or ``no trend`` (then L1 = L2 = None and ``reason`` says why)."""
    edges = [float(e) for e in edges]
    n = len(edges) - 1
    rate = [float("nan") if r is None else float(r) for r in y3_win_rate]
    used = [j for j in range(n) if decided[j] >= min_points and math.isfinite(rate[j])]
    out: dict[str, Any] = {"status": "no trend", "L1": None, "L2": None, "steady_segments": 0,
                           "transient_from": None, "reason": ""}
    if not used:
        out["reason"] = f"no segment has {min_points} decided points"
        return out
    steady_last = None
    for j in used:
        if rate[j] <= 1.0 - steady_share:
            steady_last = j
        else:
            break
    if steady_last is None:
        out["reason"] = (f"y2 wins only {100 * (1 - rate[used[0]]):.0f} % of the lowest segment "
                         f"(needs {100 * steady_share:.0f} %): no steady segment")
        return out
    first_transient = None
    for j in reversed(used):
        if j <= steady_last or rate[j] <= transient_share:
            break
        first_transient = j
    if first_transient is None:
        top = used[-1]
        out["reason"] = (f"y3 wins {100 * rate[top]:.0f} % of the top segment with data "
                         f"(needs more than {100 * transient_share:.0f} %): no transient segment")
        return out
    l1 = edges[steady_last + 1]
    l2 = edges[first_transient]
    if l2 <= l1:
        l2 = edges[first_transient + 1]
    out.update(status="calibrated", L1=l1, L2=l2, steady_segments=used.index(steady_last) + 1,
               transient_from=first_transient, reason="")
    return out


@dataclass(frozen=True)
class Reading:
    """A reading of Fig. 7: L1 where y2 stops winning ``steady_share`` of the points, L2 where y3
    wins more than ``transient_share`` up to the top (:func:`~.calibrate.derive_limits`)."""

    name: str
    steady_share: float
    transient_share: float
    about: str


#: the two readings of Fig. 7 (issue 20): the paper's words, and a stricter pair
READINGS = (
    Reading("paper_70", 0.70, 0.50, "IV-A: below L1 more than 70 % y2; beyond L2 the majority y3"),
    Reading("even_90", 0.50, 0.90, "below L1 y2 holds half; beyond L2 y3 wins 90 %"),
)
#: weights tried for a second term beside the first (weight 1)
PAIR_WEIGHTS = (0.5, 1.0, 2.0)
#: hysteresis bands tried (classifier.hysteresis; 0: the paper's alpha >= 0.5)
HYSTERESIS_CHOICES = (0.0, 0.2)
#: blend candidates (step 4): a ``span`` term ramping between these quantiles of the variable, with
#: this mpc.blend_weight_scale; ramps ending lower hand back to y2 earlier
BLEND_RAMPS = ((0.1, 0.5, 1.0), (0.1, 0.75, 1.0), (0.1, 0.9, 1.0), (0.1, 0.9, 0.5))
#: each blend again with a second, rising term of equal weight (alpha the mean of the two): the
#: rate of the previewed curvature, ramping from its least value to this quantile of its RMS. Its
#: reason: y3's beta_ss of (13) follows the path's curvature as it changes, while y2's measured beta
#: builds up behind the yaw motion, so y3 wins in curvature transitions (``ptmpc experiment
#: switching``'s windows: its win share rises with |dkappa/dt| on every car)
TRANSITION_VARIABLE, TRANSITION_SPAN = "curvature_rate", (0.0, 0.9)
#: the split reading's thresholds: this many quantiles of the variable (step 1)
SPLIT_QUANTILES = 24


#: Term.reading of :func:`lap_level_gate`'s gate: limits from the laps' planned peaks
LAP_LEVEL = "lap_level"


@dataclass(frozen=True)
class Term:
    """One variable in alpha: its direction, [L1, L2] and the reading that gave them."""

    variable: str
    direction: int
    limits: tuple[float, float]
    reading: str

    @property
    def key(self) -> str:
        return f"{self.variable}{'+' if self.direction > 0 else '-'}@{self.reading}"


@dataclass(frozen=True)
class Candidate:
    """A classifier: terms with weights, the threshold and the hysteresis."""

    terms: tuple[tuple[Term, float], ...]
    threshold: float = 0.5
    hysteresis: float = 0.0
    switch_law: str = "hard"          # mpc.switch_law
    blend_scale: float = 1.0          # mpc.blend_weight_scale (blend only)
    gate: Term | None = None          # classifier.gate_variable: alpha met by this term's membership
    gate_law: str = "and"             # classifier.gate_law: and (alpha g) or or (alpha + g - alpha g)
    name: str = ""
    score: float | None = None
    details: Mapping = field(default_factory=dict)

    @property
    def label(self) -> str:
        if self.name:
            return self.name
        parts = [f"{w:g} x {t.key}" for t, w in self.terms]
        law = f", blend x {self.blend_scale:g}" if self.switch_law == "blend" else ""
        gate = "" if self.gate is None else f", {'or ' if self.gate_law == 'or' else ''}gate {self.gate.key}"
        return " + ".join(parts) + (f", h {self.hysteresis:g}" if self.hysteresis else "") + law + gate

    def overlay(self, base_limits: Mapping[str, Sequence[float]]) -> dict:
        """The ``classifier.*`` parameter overlay: every variable's limits (``base_limits`` where no
        term sets them), weights (0 where none), directions, the threshold and the hysteresis."""
        limits = {v: [float(x) for x in base_limits[v]] for v in VARIABLES}
        weights = {v: 0.0 for v in VARIABLES}
        directions = {v: 1 for v in VARIABLES}
        if self.gate is not None:  # its limits and direction; a term of the same variable wins below
            limits[self.gate.variable] = [float(self.gate.limits[0]), float(self.gate.limits[1])]
            directions[self.gate.variable] = int(self.gate.direction)
        for term, w in self.terms:
            limits[term.variable] = [float(term.limits[0]), float(term.limits[1])]
            weights[term.variable] = float(w)
            directions[term.variable] = int(term.direction)
        out = {f"classifier.{v}_limits": limits[v] for v in VARIABLES}
        out["classifier.weights"] = [weights[v] for v in PAPER_VARIABLES]
        out["classifier.directions"] = [int(directions[v]) for v in PAPER_VARIABLES]
        for v in VARIABLES[len(PAPER_VARIABLES):]:
            out[f"classifier.{v}_weight"] = weights[v]
            out[f"classifier.{v}_direction"] = int(directions[v])
        out["classifier.transient_threshold"] = float(self.threshold)
        out["classifier.hysteresis"] = float(self.hysteresis)
        out["mpc.switch_law"] = self.switch_law
        out["mpc.blend_weight_scale"] = float(self.blend_scale)
        out["classifier.gate_variable"] = self.gate.variable if self.gate is not None else "none"
        out["classifier.gate_law"] = self.gate_law
        # a lap-level gate reads the lap's plan, as its limits were derived (lap_level_gate), unless
        # a term reads the same variable over the preview
        lap = (self.gate is not None and self.gate.reading == LAP_LEVEL
               and all(t.variable != self.gate.variable for t, _ in self.terms))
        out["classifier.plan_window"] = "lap" if lap else "preview"
        return out


# --- 1. terms ---------------------------------------------------------------------------------


def derive_directed(values: np.ndarray, e_beta: np.ndarray, e_beta_ss: np.ndarray, direction: int,
                    reading: Reading, segments: int, tie_tolerance: float, range_quantile: float,
                    min_points: int) -> dict:
    """The segments of one variable and the limits one reading gives in one direction (module
    docstring, step 1); ``limits`` (L1, L2) in the variable's own units, or None without trend."""
    seg = segment_win_rates(values, e_beta, e_beta_ss, segments, tie_tolerance, range_quantile)
    decided = [a + b for a, b in zip(seg["y2_wins"], seg["y3_wins"])]
    edges, rate = list(seg["edges"]), list(seg["y3_win_rate"])
    if direction < 0:  # read from the top down: u = -value
        edges, rate, decided = [-e for e in reversed(edges)], rate[::-1], decided[::-1]
    lim = derive_limits(edges, rate, decided, min_points, reading.steady_share, reading.transient_share)
    limits = None
    if lim["status"] == "calibrated":
        limits = (lim["L1"], lim["L2"]) if direction > 0 else (-lim["L2"], -lim["L1"])
        if limits[0] < 0.0:  # the mirrored lowest edge is the segments' 0
            limits = (0.0, limits[1])
        if not limits[0] < limits[1]:
            limits = None
            lim = {**lim, "status": "no trend", "reason": "L1 = L2 after mirroring"}
    return {"segments": seg, "status": lim["status"], "reason": lim["reason"], "limits": limits}


def derive_terms(rms: np.ndarray, e_beta: np.ndarray, e_beta_ss: np.ndarray, *, segments: int,
                 tie_tolerance: float, range_quantile: float, min_points: int,
                 variables: Sequence[str] = VARIABLES, readings: Sequence[Reading] = READINGS
                 ) -> tuple[list[Term], dict]:
    """Every (variable, direction, reading) with a trend as a :class:`Term`, and the per-variable
    table of what each gave (for the report)."""
    terms, table = [], {}
    for v in variables:
        j = VARIABLES.index(v)
        table[v] = {}
        for d in (1, -1):
            for rd in readings:
                r = derive_directed(rms[:, j], e_beta, e_beta_ss, d, rd, segments, tie_tolerance,
                                    range_quantile, min_points)
                table[v][f"{'+' if d > 0 else '-'}@{rd.name}"] = {
                    "status": r["status"], "reason": r["reason"],
                    "limits": None if r["limits"] is None else list(r["limits"])}
                if r["limits"] is not None:
                    terms.append(Term(v, d, r["limits"], rd.name))
            table[v]["segments"] = r["segments"]   # the same in both directions
    return terms, table


# --- 2. score -----------------------------------------------------------------------------------


def memberships(values: np.ndarray, limits: tuple[float, float], direction: int) -> np.ndarray:
    """Fig. 8 on an array (:func:`~path_tracking_mpc.classifier.membership`)."""
    lo, hi = limits
    mu = np.clip((np.asarray(values, dtype=float) - lo) / (hi - lo), 0.0, 1.0)
    return mu if direction > 0 else 1.0 - mu


def alphas(rms: np.ndarray, cand: Candidate) -> np.ndarray:
    """Fig. 9 at every point: sum w mu / sum w over the candidate's terms, met by the gate's
    membership by its law (classifier.gated_alpha, as classifier.condition_indicator)."""
    total = sum(w for _, w in cand.terms)
    acc = np.zeros(rms.shape[0])
    for term, w in cand.terms:
        acc += w * memberships(rms[:, VARIABLES.index(term.variable)], term.limits, term.direction)
    alpha = acc / total
    if cand.gate is not None:
        g = cand.gate
        alpha = gated_alpha(alpha, memberships(rms[:, VARIABLES.index(g.variable)], g.limits, g.direction),
                            cand.gate_law)
    return alpha


def flags_in_order(alpha: np.ndarray, laps: np.ndarray, threshold: float, hysteresis: float) -> np.ndarray:
    """The switch flag at every point, each lap from steady (as the classifier resets)."""
    out = np.zeros(alpha.size, dtype=bool)
    state, last = False, None
    for k in range(alpha.size):
        if laps[k] != last:
            state, last = False, laps[k]
        state = switch_decision(float(alpha[k]), state, threshold, hysteresis)
        out[k] = state
    return out


def lap_ratios(flags: np.ndarray, laps: np.ndarray, e_beta: np.ndarray, e_beta_ss: np.ndarray) -> dict:
    """Per lap: the stitched RMS over min(beta, beta_ss) (module docstring, step 2) and the switches."""
    out = {}
    for lap in np.unique(laps):
        m = laps == lap
        b2, s2 = e_beta[m] ** 2, e_beta_ss[m] ** 2
        best = math.sqrt(min(b2.mean(), s2.mean()))
        stitched = math.sqrt(np.where(flags[m], s2, b2).mean())
        f = flags[m].astype(int)
        out[int(lap)] = {"ratio": stitched / best if best > 0 else 1.0,
                         "switches": int(np.count_nonzero(np.diff(f))) if f.size > 1 else 0}
    return out


def proxy_score(rms: np.ndarray, laps: np.ndarray, e_beta: np.ndarray, e_beta_ss: np.ndarray,
                cand: Candidate) -> dict:
    """The candidate's open-loop score (module docstring, step 2): mean and worst lap ratio,
    the share of points it calls transient and its switches per lap."""
    flags = flags_in_order(alphas(rms, cand), laps, cand.threshold, cand.hysteresis)
    per = lap_ratios(flags, laps, e_beta, e_beta_ss)
    ratios = [p["ratio"] for p in per.values()]
    return {"mean_ratio": float(np.mean(ratios)), "max_ratio": float(np.max(ratios)),
            "transient_share": float(flags.mean()),
            "switches_per_lap": float(np.mean([p["switches"] for p in per.values()]))}


# --- 3. search ------------------------------------------------------------------------------------


def _scored(cand: Candidate, data) -> Candidate:
    s = proxy_score(*data, cand)
    return replace(cand, score=s["mean_ratio"], details=s)


def split_terms(rms: np.ndarray, laps: np.ndarray, e_beta: np.ndarray, e_beta_ss: np.ndarray,
                variables: Sequence[str] = VARIABLES) -> list[Term]:
    """The ``split`` reading (not in the paper): per variable and direction the one segment
    [q_k, q_k+1] of :data:`SPLIT_QUANTILES` quantiles whose trapezoid scores best alone (step 2),
    kept if it beats always-y2. Fig. 7 needs a majority per segment; this reads the size of the
    wins too, which is what a lap's RMS adds up."""
    data = (rms, laps, e_beta, e_beta_ss)
    always_y2 = float(np.mean([p["ratio"] for p in lap_ratios(np.zeros(laps.size, bool), laps, e_beta,
                                                              e_beta_ss).values()]))
    out = []
    for v in variables:
        q = np.unique(np.quantile(rms[:, VARIABLES.index(v)], np.linspace(0.02, 0.98, SPLIT_QUANTILES)))
        for d in (1, -1):
            best = None
            for lo, hi in zip(q[:-1], q[1:]):
                t = Term(v, d, (float(lo), float(hi)), "split")
                score = proxy_score(*data, Candidate(((t, 1.0),)))["mean_ratio"]
                if best is None or score < best[0]:
                    best = (score, t)
            if best is not None and best[0] < always_y2:
                out.append(best[1])
    return out


def span_term(rms: np.ndarray, variable: str, direction: int, quantiles: tuple[float, float]) -> Term | None:
    """A ramp between two quantiles of a variable's values, for a blend: its weight then follows
    the variable gradually instead of flipping at one value."""
    lo, hi = (float(x) for x in np.quantile(rms[:, VARIABLES.index(variable)], quantiles))
    return Term(variable, direction, (lo, hi), f"span_{quantiles[0]:g}_{quantiles[1]:g}") if hi > lo else None


def lap_level_gate(laps: Sequence[Mapping], variable: str) -> Term | None:
    """The gate a lap-level reading gives (a lap's plan is the gate's question): ``laps`` are the
    training laps, each with its ``level`` (the a_y it was planned at), its ``peak`` (the plan's
    peak of ``variable`` over the lap) and the RMS of ``beta`` and ``beta_ss`` (None: off the road).
    Per level, the median peak and the share of laps y3 wins; L2 is the lowest level's peak from
    which up y2 wins most laps at every level, L1 the peak of the level below (0 when y2 wins
    most laps at every level: the switch closed wherever the plan corners as the lowest level
    does); falling (a plan above L2 closes the switch). None when y3 wins most laps at the top."""
    levels: dict[float, list] = {}
    for lap in laps:
        levels.setdefault(float(lap["level"]), []).append(lap)
    rows = []
    for level in sorted(levels):
        group = levels[level]
        y3 = sum(1 for g in group
                 if g["beta_ss"] is not None and (g["beta"] is None or g["beta_ss"] < g["beta"]))
        rows.append((float(np.median([g["peak"] for g in group])), y3 / len(group)))
    k = len(rows)
    while k > 0 and rows[k - 1][1] < 0.5:   # the levels, from the top, where y2 wins most laps
        k -= 1
    if k == len(rows):
        return None
    lower = rows[k - 1][0] if k > 0 else 0.0
    if not lower < rows[k][0]:
        return None
    return Term(variable, -1, (lower, rows[k][0]), LAP_LEVEL)


def gate_terms(terms: Sequence[Term], variable: str, count: int) -> list[Term]:
    """Up to ``count`` gates for ``variable``: its falling terms (a high value closes the switch),
    in the order the fit found them, one per distinct pair of limits."""
    out, seen = [], set()
    for t in terms:
        if t.variable == variable and t.direction < 0 and t.limits not in seen and len(out) < count:
            seen.add(t.limits)
            out.append(t)
    return out


def with_transition(blends: Sequence[Candidate], rms: np.ndarray) -> list[Candidate]:
    """The blends, then each with the rising :data:`TRANSITION_VARIABLE` term beside its own, of
    equal weight (none when that variable's span is empty on the training points)."""
    t = span_term(rms, TRANSITION_VARIABLE, 1, TRANSITION_SPAN)
    return list(blends) + ([] if t is None else [replace(c, terms=(*c.terms, (t, 1.0))) for c in blends])


def gated_blends(blends: Sequence[Candidate], gates: Sequence[Term], laws: Sequence[str]) -> list[Candidate]:
    """The blends, then each blend met by each gate with each law (``classifier.gate_law``), gate
    by gate, law by law in ``laws`` order: what ``ptmpc calibrate`` scores in closed loop."""
    return list(blends) + [replace(c, gate=g, gate_law=law) for g in gates for law in laws for c in blends]


def search(terms: Sequence[Term], rms: np.ndarray, laps: np.ndarray, e_beta: np.ndarray,
           e_beta_ss: np.ndarray, top: int = 4) -> list[Candidate]:
    """Module docstring, step 3: the ``top`` best-scored classifiers, best first (a tie goes to the
    one with fewer terms, then the smaller hysteresis); [] without terms."""
    if not terms:
        return []
    data = (rms, laps, e_beta, e_beta_ss)
    singles = [_scored(Candidate(((t, 1.0),), hysteresis=h), data) for t in terms for h in HYSTERESIS_CHOICES]
    singles.sort(key=lambda c: (c.score, c.hysteresis))
    first = singles[0].terms[0][0]
    pairs = [_scored(Candidate(((first, 1.0), (t, w)), hysteresis=h), data)
             for t in terms if t.variable != first.variable for w in PAIR_WEIGHTS for h in HYSTERESIS_CHOICES]
    ranked = sorted(singles + pairs, key=lambda c: (c.score, len(c.terms), c.hysteresis))
    out, seen = [], set()
    for c in ranked:
        sig = (tuple((t.key, w) for t, w in c.terms), c.hysteresis)
        if sig not in seen:
            seen.add(sig)
            out.append(c)
        if len(out) == top:
            break
    return out
