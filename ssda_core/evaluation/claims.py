"""Effects with 95 % intervals and a verdict against the paper's claim.

An effect compares two arms scored on the same test choices (paired): its value is the mean of
``arm_a - arm_b`` over seeds and choices, in percentage points. Its interval is a bootstrap
over both sources of variation -- test tracks (the choices of one track are not
independent, so whole tracks are resampled) and seeds (training runs; see
:func:`paired_interval`) -- so that an effect smaller than the seeds' spread or resting on a
few tracks comes out wide.

A verdict answers two questions, each with a test of its own, each Holm-corrected over its own
family of claims (:func:`judge`):

- *Is there an effect?* The zero test: the two-sided p-value of "no effect".
- *Is its size the paper's?* The size test: the two-sided p-value of "the effect is the
  paper's". Where the raw 95 % interval holds the paper's effect the size *agrees* (no
  correction is applied to agreement: it would only make agreement easier); where the
  corrected test rejects, the effect lies *beyond* the paper's (further from zero) or *short*
  of it; between the two the size is *unclear*.

:data:`DIFFERENCE_VERDICTS` combines the two answers into the word, once. A claim of equality
(the paper's effect 0, or a claim that two arms are on a par) is decided by equivalence
instead: two one-sided tests (TOST) against a margin of +-``margin`` points, and a test that
the effect lies outside it (:data:`EQUALITY_VERDICTS`). A claim with fewer than two seeds or
two groups, or a zero-width interval, is "not decidable at this size".
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace

import numpy as np
from scipy.stats import t as student_t

ALPHA = 0.05  # each family's error rate; the raw intervals are 1 - ALPHA

# (zero test, size test) -> the verdict of a claim of a difference. The zero test: "same sign"
# (an effect on the paper's side of zero), "opposite sign", "none" (zero not rejected). The
# size test: "agrees" (the raw interval holds the paper's effect), "beyond" / "short" (the
# corrected test rejects the paper's effect, the effect further from zero / nearer it),
# "unclear" (rejected raw, not after correction).
DIFFERENCE_VERDICTS: dict[tuple[str, str], str] = {
    ("same sign", "agrees"): "reproduced",
    ("same sign", "beyond"): "larger than the paper",
    ("same sign", "short"): "smaller than the paper",
    ("same sign", "unclear"): "same sign, size unclear",
    **{("opposite sign", size): "opposite" for size in ("agrees", "beyond", "short", "unclear")},
    ("none", "agrees"): "inconclusive",
    ("none", "unclear"): "inconclusive",
    ("none", "beyond"): "inconclusive",
    ("none", "short"): "no effect found",
}
# The equivalence tests -> the verdict of a claim of equality: "equivalent" (TOST rejects an
# effect of the margin or more, corrected), "outside" (the effect lies beyond the margin,
# corrected), "neither".
EQUALITY_VERDICTS = {"equivalent": "equivalent", "outside": "not equivalent", "neither": "inconclusive"}
NOT_DECIDABLE, NO_PAPER_CLAIM = "not decidable at this size", "no paper claim"
VERDICTS = tuple(dict.fromkeys([*DIFFERENCE_VERDICTS.values(), *EQUALITY_VERDICTS.values(), NOT_DECIDABLE, NO_PAPER_CLAIM]))
KINDS = ("difference", "equality")


@dataclass(frozen=True)
class Claim:
    """One claim of the paper, measured.

    ``effect`` (arm a - arm b, points) and its raw 95 % interval [``ci_low``, ``ci_high``]; the
    paper's ``paper_effect`` (None where it gives none); ``kind``, "difference" or "equality"
    (the paper says the arms are on a par; ``margin``: the equivalence margin in points); the
    ``verdict`` (:data:`VERDICTS`); what it rests on: ``se`` and ``dof`` of the effect, the
    ``seeds`` and ``groups`` (tracks or sequences) resampled. The tests, each p-value raw and
    Holm-adjusted over its family (None where the claim is in none): ``p_value`` /
    ``p_adjusted`` of "no effect", ``p_size`` / ``p_size_adjusted`` of "the paper's effect",
    ``p_equivalent`` / ``p_equivalent_adjusted`` (TOST) and ``p_outside`` /
    ``p_outside_adjusted`` ("within the margin"); [``ci_low_corrected``, ``ci_high_corrected``]:
    the raw interval widened to the zero test's corrected level (it holds zero exactly when
    ``p_adjusted`` is at least 0.05).
    """
    effect: float
    ci_low: float
    ci_high: float
    paper_effect: float | None
    verdict: str
    se: float = float("nan")
    dof: float = float("nan")
    p_value: float = float("nan")
    seeds: int = 0
    groups: int = 0
    ci_low_corrected: float | None = None
    ci_high_corrected: float | None = None
    kind: str = "difference"
    margin: float | None = None
    p_adjusted: float | None = None
    p_size: float | None = None
    p_size_adjusted: float | None = None
    p_equivalent: float | None = None
    p_equivalent_adjusted: float | None = None
    p_outside: float | None = None
    p_outside_adjusted: float | None = None

    @property
    def decidable(self) -> bool:
        """Two seeds and two groups at least (both variances estimated) and an interval of
        non-zero width: a zero-width one would decide every test at p = 0."""
        return self.seeds >= 2 and self.groups >= 2 and np.isfinite(self.se) and self.se > 0

    def to_json(self) -> dict:
        """The fields, a non-finite number (a zero-variance claim's dof) as None: strict JSON."""
        return {k: None if isinstance(v, float) and not np.isfinite(v) else v for k, v in asdict(self).items()}

    @classmethod
    def from_json(cls, data: dict) -> "Claim":
        """A claim as :meth:`to_json` wrote it (an earlier file's missing fields at their defaults)."""
        fields = {k: v for k, v in data.items() if k in cls.__dataclass_fields__}
        for k in ("se", "dof", "p_value"):
            if fields.get(k) is None:
                fields[k] = float("inf") if k == "dof" else float("nan")
        return cls(**fields)


def signed(x: float, digits: int = 2) -> str:
    """A number with its sign, as the claims tables print effects.

    Args:
        x: the number.
        digits: decimals.

    Returns:
        The text; a value that rounds to zero prints as ``+0.00``, never ``-0.00``.

    Example:
        >>> signed(1.234), signed(-0.001), signed(-2.5, 1)
        ('+1.23', '+0.00', '-2.5')
    """
    text = f"{x:+.{digits}f}"
    return "+" + text[1:] if float(text) == 0 else text


def _t_sf(x: float, dof: float) -> float:
    return float(student_t.sf(x, dof))


def zero_p(c: Claim) -> float:
    """Two-sided p-value of "no effect"."""
    return float(min(1.0, 2.0 * _t_sf(abs(c.effect) / c.se, c.dof)))


def size_p(c: Claim) -> float:
    """Two-sided p-value of "the effect is the paper's"."""
    return float(min(1.0, 2.0 * _t_sf(abs(c.effect - c.paper_effect) / c.se, c.dof)))


def equivalent_p(c: Claim) -> float:
    """TOST: the larger of the one-sided p-values of "the effect is -margin or less" and "the
    effect is +margin or more"; below alpha, the effect is within +-margin."""
    return max(_t_sf((c.effect + c.margin) / c.se, c.dof), _t_sf((c.margin - c.effect) / c.se, c.dof))


def outside_p(c: Claim) -> float:
    """Two-sided p-value of "the effect is within +-margin": below alpha, it lies outside."""
    return float(min(1.0, 2.0 * min(_t_sf((c.effect - c.margin) / c.se, c.dof),
                                    _t_sf((-c.effect - c.margin) / c.se, c.dof))))


def holm_adjusted(p_values: dict[str, float]) -> dict[str, float]:
    """Holm's step-down adjusted p-values of one family.

    Example:
        >>> {k: round(v, 6) for k, v in holm_adjusted({"a": 0.01, "b": 0.04, "c": 0.03}).items()}
        {'a': 0.03, 'b': 0.06, 'c': 0.06}
    """
    order = sorted(p_values, key=p_values.get)
    m, running, out = len(order), 0.0, {}
    for rank, name in enumerate(order):
        running = max(running, min(1.0, (m - rank) * p_values[name]))
        out[name] = running
    return {name: out[name] for name in p_values}


def size_answer(c: Claim, alpha: float = ALPHA) -> str:
    """The size test's answer for a claim with ``p_size`` (and ``p_size_adjusted``) set."""
    if c.p_size >= alpha:
        return "agrees"
    if c.p_size_adjusted is None or c.p_size_adjusted >= alpha:
        return "unclear"
    return "beyond" if abs(c.effect) > abs(c.paper_effect) and np.sign(c.effect) == np.sign(c.paper_effect) else "short"


def verdict_of(c: Claim, alpha: float = ALPHA) -> str:
    """The verdict of a claim whose tests :func:`judge` has run: :data:`DIFFERENCE_VERDICTS` or
    :data:`EQUALITY_VERDICTS` read from its adjusted p-values.

    Args:
        c: the claim, its p-values set (:func:`judge` calls this for each of its claims).
        alpha: each family's error rate.

    Returns:
        One of :data:`VERDICTS`.

    Example:
        >>> c = Claim(5.0, 1.0, 9.0, 1.0, "", se=2.0, dof=14.0, seeds=6, groups=12, p_adjusted=0.03, p_size=0.06)
        >>> verdict_of(c), verdict_of(replace(c, p_size=0.01, p_size_adjusted=0.02))
        ('reproduced', 'larger than the paper')
    """
    if c.paper_effect is None:
        return NO_PAPER_CLAIM
    if not c.decidable:
        return NOT_DECIDABLE
    if c.kind == "equality":
        answer = ("equivalent" if c.p_equivalent_adjusted < alpha else
                  "outside" if c.p_outside_adjusted < alpha else "neither")
        return EQUALITY_VERDICTS[answer]
    zero = "none" if c.p_adjusted >= alpha else "same sign" if np.sign(c.effect) == np.sign(c.paper_effect) else "opposite sign"
    return DIFFERENCE_VERDICTS[(zero, size_answer(c, alpha))]


@dataclass(frozen=True)
class Interval:
    """A paired effect's estimate: ``effect``, its ``low`` and ``high`` ends at the level asked,
    its standard error ``se`` and the ``dof`` of its Student's t."""

    effect: float
    low: float
    high: float
    se: float
    dof: float


def paired_bootstrap(diff: np.ndarray, groups: np.ndarray, n_boot: int = 2000, seed: int = 0,
                     level: float = 0.95) -> tuple[float, float, float]:
    """The effect and its interval of :func:`paired_interval`, as a tuple.

    Args:
        diff: (S, T) differences of S seeds on T choices.
        groups: (T,) the track of each choice.
        n_boot: bootstrap resamples of the tracks.
        seed: the resampling's seed.
        level: the interval's coverage.

    Returns:
        (effect, low, high).

    Example:
        >>> rng = np.random.default_rng(0)
        >>> effect, low, high = paired_bootstrap(1.0 + rng.normal(0, 1, (3, 200)), np.arange(200) // 4)
        >>> low < 1.0 < high, round(effect, 2)
        (True, 0.98)
    """
    i = paired_interval(diff, groups, n_boot, seed, level)
    return i.effect, i.low, i.high


def paired_interval(diff: np.ndarray, groups: np.ndarray, n_boot: int = 2000, seed: int = 0,
                    level: float = 0.95) -> Interval:
    """The mean of paired differences and its confidence interval, over seeds and tracks.

    The mean varies with the seeds (a training run shifts every choice), the tracks (a track's
    choices go together) and the choices' own noise. Resampling seeds and tracks at once (the
    "pigeonhole" bootstrap) counts that noise about three times over (Owen 2007) and made the
    interval too wide to ever miss on simulated SOT data (tests/ssda_core/evaluation/test_claims.py). So
    the variance has two parts: the tracks', bootstrapped by resampling tracks with every seed
    kept (which also covers the noise), and the seeds' own, the variance of the per-seed means
    less what the noise explains (a random-effects moment estimate). The interval is the effect
    +- Student's t at their Welch-Satterthwaite degrees of freedom times the combined standard
    error. On simulated experiments with 5 seeds it covers the true effect 94 % of the time where
    the tracks dominate and 90 % where the seeds do. With one seed there is no seed share to
    estimate: the interval covers the tracks only.

    Args:
        diff: (S, T) differences of S seeds on T choices (arm a minus arm b).
        groups: (T,) the track of each choice (choices of one track are resampled together).
        n_boot: bootstrap resamples of the tracks.
        seed: the resampling's seed.
        level: the interval's coverage.

    Returns:
        The :class:`Interval`.

    Raises:
        ValueError: ``diff`` is not (S, T) with one group per choice.

    Example:
        >>> rng = np.random.default_rng(0)
        >>> i = paired_interval(1.0 + rng.normal(0, 1, (3, 200)), np.arange(200) // 4)
        >>> i.low < 1.0 < i.high, round(i.effect, 2), i.se > 0
        (True, 0.98, True)
    """
    diff = np.asarray(diff, dtype=np.float64)
    if diff.ndim != 2 or diff.shape[1] != len(groups) or diff.size == 0:
        raise ValueError(f"diff must be (seeds, choices) with one group per choice, got {diff.shape} and {len(groups)}")
    s, t = diff.shape
    _, g = np.unique(groups, return_inverse=True)
    k = int(g.max()) + 1
    per_group = np.zeros(k)
    np.add.at(per_group, g, diff.mean(axis=0))  # each track's choices summed, averaged over seeds
    sizes = np.bincount(g, minlength=k).astype(np.float64)
    effect = float(diff.mean())
    rng = np.random.default_rng(seed)
    counts = rng.multinomial(k, np.full(k, 1.0 / k), size=n_boot).astype(np.float64)  # (B, K)
    # The bootstrap variance of a mean over k groups is the plug-in one, k - 1 / k of the
    # unbiased: scaled back, which matters with a dozen test sequences as the groups.
    track_var = float(((counts @ per_group) / (counts @ sizes)).var(ddof=1)) * k / max(k - 1, 1)
    seed_var = 0.0
    if s > 1:
        seed_means = diff.mean(axis=1)
        residual = diff - seed_means[:, None] - diff.mean(axis=0)[None, :] + effect
        noise = float((residual ** 2).sum() / ((s - 1) * (t - 1))) if t > 1 else 0.0
        seed_var = max(0.0, float(seed_means.var(ddof=1)) - noise / t) / s
    return _combined(effect, track_var, seed_var, k, s, level)


def _combined(effect: float, group_var: float, seed_var: float, k: int, s: int, level: float) -> Interval:
    """The interval of an effect whose variance has a share from ``k`` resampled groups and one
    from ``s`` seeds: Student's t at their Welch-Satterthwaite degrees of freedom."""
    total = group_var + seed_var
    if total == 0.0:
        return Interval(effect, effect, effect, 0.0, float("inf"))
    dof = float(total ** 2 / (group_var ** 2 / max(k - 1, 1) + (seed_var ** 2 / (s - 1) if s > 1 else 0.0)))
    se = float(np.sqrt(total))
    half = float(student_t.ppf(0.5 + level / 2, dof)) * se
    return Interval(effect, float(effect - half), float(effect + half), se, dof)


def resampled_interval(statistic, groups: int, n_boot: int = 2000, seed: int = 0, level: float = 0.95) -> Interval:
    """The interval of an effect that is no mean over groups (AMOTA pooled over sequences: its
    thresholds come from the pool), by resampling whole groups and computing it again.

    ``statistic(weights)`` gives the (S,) per-seed effects with group ``g`` counted
    ``weights[g]`` times; the effect is their mean at weight 1 each. The variance has the groups'
    share (the bootstrap variance of the seeds' mean, scaled by k / (k - 1) as in
    :func:`paired_interval`) and the seeds' (their effects' variance / S, which also holds the
    seed-by-group interaction the bootstrap counts: on the safe side), combined as there.
    Resamples where the statistic is undefined (NaN: no truth drawn) are left out.

    Args:
        statistic: (K,) int weights -> (S,) per-seed effects.
        groups: K, the groups resampled.
        n_boot: resamples.
        seed: the resampling's seed.
        level: the interval's coverage.

    Returns:
        The :class:`Interval`.

    Example:
        >>> values = np.array([1.0, 3.0, 2.0, 4.0, 0.5, 2.5])
        >>> i = resampled_interval(lambda w: np.array([w @ values / w.sum()]), len(values))
        >>> round(i.effect, 2), i.low < 2.17 < i.high
        (2.17, True)
    """
    k = int(groups)
    base = np.asarray(statistic(np.ones(k, np.int64)), np.float64)
    effect, s = float(base.mean()), len(base)
    rng = np.random.default_rng(seed)
    draws = np.array([np.mean(statistic(w)) for w in rng.multinomial(k, np.full(k, 1.0 / k), size=n_boot)])
    draws = draws[np.isfinite(draws)]
    group_var = float(draws.var(ddof=1)) * k / max(k - 1, 1) if len(draws) > 1 else 0.0
    seed_var = float(base.var(ddof=1)) / s if s > 1 else 0.0
    return _combined(effect, group_var, seed_var, k, s, level)


def claim(a: np.ndarray, b: np.ndarray, groups: np.ndarray, paper_effect: float | None, scale: float = 100.0,
          seed: int = 0, kind: str = "difference", margin: float | None = None, n_boot: int = 2000) -> Claim:
    """The claim "arm a differs from arm b as the paper says" (or, ``kind="equality"``, "is on a
    par with it within +-``margin`` points"), judged on paired per-seed, per-choice scores.

    Args:
        a: (S, T) arm a's scores (1 correct / 0 wrong for SOT), seeds by choices.
        b: (S, T) arm b's, on the same choices.
        groups: (T,) the track (or sequence) of each choice.
        paper_effect: the paper's a - b in points, or None where it states none.
        scale: the effect's units per score unit (100: percentage points).
        seed: the bootstrap's seed.
        kind: "difference" or "equality"; a paper effect of 0 is a claim of equality.
        margin: the equivalence margin (points) of a claim of equality.
        n_boot: bootstrap resamples.

    Returns:
        A :class:`Claim`: the effect, its interval (:func:`paired_interval`), the paper's effect
        and its verdict as a family of one (:func:`judge` decides a family of them together).

    Example:
        >>> rng = np.random.default_rng(1)
        >>> b = (rng.random((3, 300)) < 0.5).astype(float)
        >>> a = np.maximum(b, rng.random((3, 300)) < 0.3)
        >>> c = claim(a, b, np.arange(300) // 3, paper_effect=3.6)
        >>> c.verdict, c.ci_low > 3.6, c.seeds, c.groups
        ('larger than the paper', True, 3, 100)
        >>> claim([[50.01]], [[50.0]], np.array([0]), paper_effect=0.01, scale=1.0).verdict
        'not decidable at this size'
    """
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    i = paired_interval(scale * (a - b), groups, n_boot=n_boot, seed=seed)
    return interval_claim(i, int(a.shape[0]), int(len(np.unique(groups))), paper_effect, kind, margin)


def interval_claim(i: Interval, seeds: int, groups: int, paper_effect: float | None, kind: str = "difference",
                   margin: float | None = None) -> Claim:
    """The claim of an effect measured as ``i`` over ``seeds`` seeds and ``groups`` groups,
    judged as a family of one.

    Args:
        i: the effect's :class:`Interval`.
        seeds: training runs it rests on.
        groups: groups (tracks, sequences) resampled.
        paper_effect: the paper's effect in points, or None.
        kind: "difference" or "equality" (a paper effect of 0 is one of equality).
        margin: the equivalence margin of a claim of equality.

    Returns:
        The judged :class:`Claim`.

    Example:
        >>> interval_claim(Interval(5.0, 1.0, 9.0, 2.0, 14.0), 6, 12, 1.0).verdict
        'reproduced'
    """
    if paper_effect is not None and paper_effect == 0.0:
        kind = "equality"
    c = Claim(i.effect, i.low, i.high, paper_effect, NO_PAPER_CLAIM, i.se, i.dof, float("nan"), seeds, groups,
              i.low, i.high, kind=kind, margin=margin)
    return judge({"claim": c})["claim"]


def judge(claims: dict[str, Claim], alpha: float = ALPHA, family: str = "paper") -> dict[str, Claim]:
    """Every test of a family of claims, each Holm-corrected over its own members, and the verdicts.

    The zero family: every decidable claim of a difference with a paper effect (``family="all"``:
    every decidable claim of a difference, for an experiment whose questions are its own, as
    ``experiment uncertainty``'s). The size family: the decidable claims of a difference with
    a paper effect. The equivalence family: the decidable claims of equality (TOST and the
    test of "outside the margin" each corrected over it). The corrected interval is the raw one
    widened to level 1 - alpha x p / p_adjusted of the zero test (it holds zero exactly when
    the adjusted p-value is at least ``alpha``); the raw interval stays. The same numbers give
    the same verdict in every run: nothing but the p-values and the family decide it.

    Args:
        claims: name -> :class:`Claim` (its own verdict and p-values are recomputed).
        alpha: each family's error rate.
        family: "paper" or "all" (the zero family, above).

    Returns:
        name -> the judged :class:`Claim`, in the same order.

    Raises:
        ValueError: an unknown family or kind, or a claim of equality without a margin.

    Example:
        >>> rng = np.random.default_rng(2)
        >>> b = (rng.random((4, 400)) < 0.5).astype(float)
        >>> small = claim(np.maximum(b, rng.random((4, 400)) < 0.04), b, np.arange(400) // 4, paper_effect=2.0)
        >>> family = judge({f"claim {k}": small for k in range(30)})
        >>> small.ci_low > 0, family["claim 0"].ci_low_corrected < small.ci_low, family["claim 0"].p_adjusted > small.p_value
        (True, True, True)
    """
    if family not in ("paper", "all"):
        raise ValueError(f"family must be 'paper' or 'all', got {family!r}")
    for name, c in claims.items():
        if c.kind not in KINDS:
            raise ValueError(f"{name}: kind must be one of {', '.join(KINDS)}, got {c.kind!r}")
        if c.kind == "equality" and c.decidable and (c.margin is None or not c.margin > 0):
            raise ValueError(f"{name}: a claim of equality needs a positive margin, got {c.margin!r}")
    difference = {n: c for n, c in claims.items() if c.decidable and c.kind == "difference"}
    zero_family = {n: zero_p(c) for n, c in difference.items() if family == "all" or c.paper_effect is not None}
    size_family = {n: size_p(c) for n, c in difference.items() if c.paper_effect is not None}
    equality = {n: c for n, c in claims.items() if c.decidable and c.kind == "equality"}
    zero_adj, size_adj = holm_adjusted(zero_family), holm_adjusted(size_family)
    equivalent_adj = holm_adjusted({n: equivalent_p(c) for n, c in equality.items()})
    outside_adj = holm_adjusted({n: outside_p(c) for n, c in equality.items()})
    out = {}
    for name, c in claims.items():
        fields: dict = dict(p_adjusted=None, p_size=None, p_size_adjusted=None, p_equivalent=None, p_equivalent_adjusted=None,
                            p_outside=None, p_outside_adjusted=None, ci_low_corrected=c.ci_low, ci_high_corrected=c.ci_high)
        fields["p_value"] = zero_p(c) if c.decidable else (0.0 if c.effect != 0.0 else 1.0)
        if name in zero_adj:
            fields["p_adjusted"] = zero_adj[name]
            level_alpha = alpha * fields["p_value"] / zero_adj[name] if zero_adj[name] > 0 else alpha
            half = float(student_t.ppf(1.0 - level_alpha / 2.0, c.dof)) * c.se
            fields["ci_low_corrected"], fields["ci_high_corrected"] = c.effect - half, c.effect + half
        if name in size_adj:
            fields["p_size"], fields["p_size_adjusted"] = size_family[name], size_adj[name]
        if name in equality:
            fields.update(p_equivalent=equivalent_p(c), p_equivalent_adjusted=equivalent_adj[name],
                          p_outside=outside_p(c), p_outside_adjusted=outside_adj[name])
        judged = replace(c, **fields)
        out[name] = replace(judged, verdict=verdict_of(judged, alpha))
    return out


def claim_cells(c: Claim) -> dict[str, str]:
    """A judged claim's cells as the claims tables print them: ``effect`` with its raw interval,
    ``paper``, ``zero`` (the zero test's p-value, Holm-adjusted in brackets), ``size`` (the size
    test's, or for a claim of equality TOST's within its margin) and ``verdict``.

    Args:
        c: a claim :func:`judge` has judged.

    Returns:
        The cells, text.

    Example:
        >>> c = judge({"c": Claim(5.0, 1.0, 9.0, 1.0, "", se=2.0, dof=14.0, seeds=6, groups=12)})["c"]
        >>> cells = claim_cells(c)
        >>> cells["effect"], cells["zero"], cells["size"], cells["verdict"]
        ('+5.00 [+1.00, +9.00]', '0.025 (0.025)', '0.065 (0.065)', 'reproduced')
    """
    def p(raw, adjusted):
        return "-" if raw is None else f"{raw:.2g} ({adjusted:.2g})" if adjusted is not None else f"{raw:.2g}"

    equality = c.kind == "equality" and c.margin is not None
    size = (f"within ±{c.margin:g}: {p(c.p_equivalent, c.p_equivalent_adjusted)}" if equality else p(c.p_size, c.p_size_adjusted))
    verdict = f"equivalent within ±{c.margin:g}" if c.verdict == "equivalent" else c.verdict
    return {"effect": f"{signed(c.effect)} [{signed(c.ci_low)}, {signed(c.ci_high)}]",
            "paper": "-" if c.paper_effect is None else signed(c.paper_effect),
            "zero": p(c.p_value, c.p_adjusted) if c.p_adjusted is not None else "-", "size": size, "verdict": verdict}


def claims_table(judged: dict[str, Claim], first: tuple[str, str] = ("claim", "effect [95 % interval]"),
                 extra: dict | None = None) -> list[str]:
    """The markdown table of judged claims every claims block prints: a row each, the cells of
    :func:`claim_cells`, header first.

    Args:
        judged: name -> a claim :func:`judge` has judged, in the order printed.
        first: the first two columns' headings (the name's and the effect's).
        extra: heading -> function of the claim, for columns after the verdict.

    Returns:
        The table's lines.

    Example:
        >>> c = judge({"c": Claim(5.0, 1.0, 9.0, 1.0, "", se=2.0, dof=14.0, seeds=6, groups=12)})["c"]
        >>> claims_table({"a vs b": c})[2]
        '| a vs b | +5.00 [+1.00, +9.00] | +1.00 | 0.025 (0.025) | 0.065 (0.065) | reproduced |'
    """
    extra = extra or {}
    heads = [*first, "paper", "no effect? p", "the paper's size? p", "verdict", *extra]
    lines = ["| " + " | ".join(heads) + " |", "|" + "---|" * len(heads)]
    for name, c in judged.items():
        cells = claim_cells(c)
        row = [name, cells["effect"], cells["paper"], cells["zero"], cells["size"], cells["verdict"], *(f(c) for f in extra.values())]
        lines.append("| " + " | ".join(row) + " |")
    return lines
