"""Effects with 95 % intervals and a verdict against the paper's claim.

An effect compares two arms scored on the same test choices (paired): its value is the mean of
``arm_a - arm_b`` over seeds and choices, in percentage points. Its interval is a bootstrap
over both sources of variation -- test tracks (the choices of one track are not
independent, so whole tracks are resampled) and seeds (training runs; see
:func:`paired_bootstrap`) -- so that an effect smaller than the seeds' spread or resting on a
few tracks comes out wide.

The verdict weighs the size of the effect, not only its sign (:func:`verdict`): it asks
whether the interval holds zero and whether it holds the paper's effect. The claims of one
experiment are many and correlated, so :func:`holm` widens each interval to the level at which
Holm's step-down correction would decide it, and the verdict reads the widened one; the raw
interval is kept beside it. A claim with one seed or one group has no estimate of one of its
variances, and is "not decidable at this size".
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace

import numpy as np
from scipy.stats import t as student_t

VERDICTS = ("reproduced", "larger than the paper", "smaller than the paper", "no effect found", "opposite",
            "inconclusive", "not decidable at this size", "no paper claim")


@dataclass(frozen=True)
class Claim:
    """One claim of the paper, measured: ``effect`` (arm a - arm b, points), its raw 95 %
    interval [``ci_low``, ``ci_high``], the paper's ``paper_effect`` (None where it gives none),
    the ``verdict`` (:data:`VERDICTS`, read from the corrected interval), and what it rests on:
    ``se`` and ``dof`` of the effect, the two-sided ``p_value`` of "no effect", the ``seeds`` and
    ``groups`` (tracks or sequences) resampled, and the Holm-corrected interval
    [``ci_low_corrected``, ``ci_high_corrected``] (the raw one until :func:`holm` is applied).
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

    @property
    def decidable(self) -> bool:
        """Two seeds and two groups at least: both variances estimated."""
        return self.seeds >= 2 and self.groups >= 2

    def to_json(self) -> dict:
        """The fields, a non-finite number (a zero-variance claim's dof) as None: strict JSON."""
        return {k: None if isinstance(v, float) and not np.isfinite(v) else v for k, v in asdict(self).items()}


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


def verdict(ci_low: float, ci_high: float, paper_effect: float | None, decidable: bool = True) -> str:
    """What an interval says about a claim of the paper, by the size of the effect.

    Args:
        ci_low: the interval's lower end.
        ci_high: its upper end.
        paper_effect: the paper's effect (a - b), or None where the paper states none.
        decidable: two seeds and two groups at least (else an interval is missing a variance).

    Returns:
        "no paper claim" (no paper effect); "not decidable at this size"; with zero in the
        interval, "inconclusive" (the paper's effect in it too) or "no effect found" (not); with
        zero out, "opposite" (the other side of zero), "reproduced" (the paper's effect in it),
        "larger than the paper" or "smaller than the paper" (same side, the paper's effect out).
        A paper effect of exactly 0 (no difference) is "reproduced" by an interval holding zero,
        "larger than the paper" by one that does not.

    Example:
        >>> verdict(+9.17, +17.31, 3.6), verdict(-1.15, +1.36, 1.7), verdict(0.5, 2.0, 1.1)
        ('larger than the paper', 'no effect found', 'reproduced')
        >>> verdict(-0.04, +1.2, 0.7), verdict(-2.0, -0.5, 1.0), verdict(0.1, 0.3, 1.0)
        ('inconclusive', 'opposite', 'smaller than the paper')
        >>> verdict(0.01, 0.01, 0.0), verdict(0.5, 2.0, None), verdict(0.5, 2.0, 1.0, decidable=False)
        ('larger than the paper', 'no paper claim', 'not decidable at this size')
    """
    if paper_effect is None:
        return "no paper claim"
    if not decidable:
        return "not decidable at this size"
    holds_zero, holds_paper = ci_low <= 0.0 <= ci_high, ci_low <= paper_effect <= ci_high
    if paper_effect == 0.0:
        return "reproduced" if holds_zero else "larger than the paper"
    if holds_zero:
        return "inconclusive" if holds_paper else "no effect found"
    if (ci_low > 0) != (paper_effect > 0):
        return "opposite"
    if holds_paper:
        return "reproduced"
    beyond = ci_low > paper_effect if paper_effect > 0 else ci_high < paper_effect
    return "larger than the paper" if beyond else "smaller than the paper"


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
    total = track_var + seed_var
    if total == 0.0:
        return Interval(effect, effect, effect, 0.0, float("inf"))
    # Welch-Satterthwaite degrees of freedom: the seed share rests on s values, the track share on k.
    dof = float(total ** 2 / (track_var ** 2 / max(k - 1, 1) + (seed_var ** 2 / (s - 1) if s > 1 else 0.0)))
    se = float(np.sqrt(total))
    half = float(student_t.ppf(0.5 + level / 2, dof)) * se
    return Interval(effect, float(effect - half), float(effect + half), se, dof)


def claim(a: np.ndarray, b: np.ndarray, groups: np.ndarray, paper_effect: float | None, scale: float = 100.0,
          seed: int = 0) -> Claim:
    """The claim "arm a differs from arm b as the paper says", judged on paired per-seed,
    per-choice scores.

    Args:
        a: (S, T) arm a's scores (1 correct / 0 wrong for SOT), seeds by choices.
        b: (S, T) arm b's, on the same choices.
        groups: (T,) the track (or sequence) of each choice.
        paper_effect: the paper's a - b in points, or None where it states none.
        scale: the effect's units per score unit (100: percentage points).
        seed: the bootstrap's seed.

    Returns:
        A :class:`Claim`: the effect, its interval (:func:`paired_interval`), the paper's effect
        and the :func:`verdict` of the raw interval (:func:`holm` corrects a family of them).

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
    i = paired_interval(scale * (a - b), groups, seed=seed)
    seeds, n_groups = int(a.shape[0]), int(len(np.unique(groups)))
    p = _p_value(i)
    decidable = seeds >= 2 and n_groups >= 2
    return Claim(i.effect, i.low, i.high, paper_effect, verdict(i.low, i.high, paper_effect, decidable), i.se, i.dof, p,
                 seeds, n_groups, i.low, i.high)


def _p_value(i: Interval) -> float:
    """Two-sided p-value of "no effect" from the effect's t statistic."""
    if i.se == 0.0:
        return 0.0 if i.effect != 0.0 else 1.0
    return float(2.0 * student_t.sf(abs(i.effect) / i.se, i.dof))


def holm(claims: dict[str, Claim], alpha: float = 0.05, family: str = "paper") -> dict[str, Claim]:
    """The claims of one experiment with Holm's correction for testing many at once.

    The family is every decidable claim with a paper effect (or every decidable claim). Holm's step-down adjusted
    p-value of each is computed from the raw ones; its corrected interval is the raw one widened
    to level 1 - alpha x p / p_adjusted, the level at which it holds zero exactly when the
    adjusted p-value is at least ``alpha`` (so the corrected interval decides "no effect" as
    Holm does). The verdict is read from it; the raw interval stays.

    Args:
        claims: name -> :class:`Claim`.
        alpha: the family's error rate (1 - the raw intervals' level).
        family: "paper" (the claims with a paper effect) or "all" (every decidable claim: an
            experiment whose questions are its own, as ``experiment uncertainty``'s).

    Returns:
        name -> the corrected :class:`Claim`, in the same order.

    Example:
        >>> rng = np.random.default_rng(2)
        >>> b = (rng.random((4, 400)) < 0.5).astype(float)
        >>> small = claim(np.maximum(b, rng.random((4, 400)) < 0.04), b, np.arange(400) // 4, paper_effect=2.0)
        >>> family = {f"claim {k}": small for k in range(30)}
        >>> corrected = holm(family)["claim 0"]
        >>> small.ci_low > 0, corrected.ci_low_corrected < small.ci_low
        (True, True)
    """
    if family not in ("paper", "all"):
        raise ValueError(f"family must be 'paper' or 'all', got {family!r}")
    members = [n for n, c in claims.items() if (family == "all" or c.paper_effect is not None) and c.decidable]
    order = sorted(members, key=lambda n: claims[n].p_value)
    m, running, adjusted = len(order), 0.0, {}
    for rank, name in enumerate(order):
        running = max(running, min(1.0, (m - rank) * claims[name].p_value))
        adjusted[name] = running
    out = {}
    for name, c in claims.items():
        if name not in adjusted or c.se == 0.0 or not np.isfinite(c.se):
            out[name] = c
            continue
        level_alpha = alpha * c.p_value / adjusted[name] if adjusted[name] > 0 else alpha
        half = float(student_t.ppf(1.0 - level_alpha / 2.0, c.dof)) * c.se
        low, high = c.effect - half, c.effect + half
        out[name] = replace(c, ci_low_corrected=low, ci_high_corrected=high,
                            verdict=verdict(low, high, c.paper_effect, c.decidable))
    return out
