"""Effects with 95 % intervals and a verdict against the paper's claim.

An effect compares two arms scored on the same test choices (paired): its value is the mean of
``arm_a - arm_b`` over seeds and choices, in percentage points. Its interval is a bootstrap
over both sources of variation -- test tracks (the choices of one track are not
independent, so whole tracks are resampled) and seeds (training runs; see
:func:`paired_bootstrap`) -- so that an effect smaller than the seeds' spread or resting on a
few tracks comes out wide.

The verdict reads the interval against the sign of the paper's effect: ``reproduced`` when the
whole interval lies on the paper's side of zero, ``refuted`` when it lies on the other side,
``inconclusive`` when it spans zero.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from scipy.stats import t as student_t

VERDICTS = ("reproduced", "refuted", "inconclusive")


@dataclass(frozen=True)
class Claim:
    """One claim of the paper, measured: ``effect`` (arm a - arm b, points), its interval
    [``ci_low``, ``ci_high``], the paper's ``paper_effect`` (None where it gives none) and the
    ``verdict`` (:data:`VERDICTS`).
    """
    effect: float
    ci_low: float
    ci_high: float
    paper_effect: float | None
    verdict: str

    def to_json(self) -> dict:
        return asdict(self)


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


def verdict(ci_low: float, ci_high: float, expected_sign: float) -> str:
    """What an interval says about a claim of the paper.

    Args:
        ci_low: the interval's lower end.
        ci_high: its upper end.
        expected_sign: > 0: the paper says arm a is better; < 0: worse.

    Returns:
        "reproduced" (the interval excludes zero on the paper's side), "refuted" (on the other
        side) or "inconclusive" (it holds zero).

    Example:
        >>> verdict(0.5, 2.0, +1), verdict(-2.0, -0.5, +1), verdict(-0.5, 2.0, +1)
        ('reproduced', 'refuted', 'inconclusive')
    """
    if ci_low > 0 or ci_high < 0:
        return "reproduced" if (ci_low > 0) == (expected_sign > 0) else "refuted"
    return "inconclusive"


def paired_bootstrap(diff: np.ndarray, groups: np.ndarray, n_boot: int = 2000, seed: int = 0,
                     level: float = 0.95) -> tuple[float, float, float]:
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
        (effect, low, high).

    Raises:
        ValueError: ``diff`` is not (S, T) with one group per choice.

    Example:
        >>> rng = np.random.default_rng(0)
        >>> diff = 1.0 + rng.normal(0, 1, (3, 200))
        >>> effect, low, high = paired_bootstrap(diff, np.arange(200) // 4)
        >>> low < 1.0 < high, round(effect, 2)
        (True, 0.98)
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
    track_var = float(((counts @ per_group) / (counts @ sizes)).var(ddof=1))
    seed_var = 0.0
    if s > 1:
        seed_means = diff.mean(axis=1)
        residual = diff - seed_means[:, None] - diff.mean(axis=0)[None, :] + effect
        noise = float((residual ** 2).sum() / ((s - 1) * (t - 1))) if t > 1 else 0.0
        seed_var = max(0.0, float(seed_means.var(ddof=1)) - noise / t) / s
    total = track_var + seed_var
    if total == 0.0:
        return effect, effect, effect
    # Welch-Satterthwaite degrees of freedom: the seed share rests on s values, the track share on k.
    dof = total ** 2 / (track_var ** 2 / max(k - 1, 1) + (seed_var ** 2 / (s - 1) if s > 1 else 0.0))
    half = float(student_t.ppf(0.5 + level / 2, dof)) * np.sqrt(total)
    return effect, float(effect - half), float(effect + half)


def claim(a: np.ndarray, b: np.ndarray, groups: np.ndarray, paper_effect: float | None, expected_sign: float | None = None,
          scale: float = 100.0, seed: int = 0) -> Claim:
    """The claim "arm a differs from arm b as the paper says", judged on paired per-seed,
    per-choice scores.

    Args:
        a: (S, T) arm a's scores (1 correct / 0 wrong for SOT), seeds by choices.
        b: (S, T) arm b's, on the same choices.
        groups: (T,) the track of each choice.
        paper_effect: the paper's a - b in points, or None where it gives none.
        expected_sign: the sign the paper claims, when ``paper_effect`` does not give it.
        scale: the effect's units per score unit (100: percentage points).
        seed: the bootstrap's seed.

    Returns:
        A :class:`Claim`: the effect, its interval (:func:`paired_bootstrap`), the paper's effect
        and the :func:`verdict` ("inconclusive" without a sign to test).

    Example:
        >>> rng = np.random.default_rng(1)
        >>> b = (rng.random((3, 300)) < 0.5).astype(float)
        >>> a = np.maximum(b, rng.random((3, 300)) < 0.3)
        >>> c = claim(a, b, np.arange(300) // 3, paper_effect=3.6)
        >>> c.verdict, c.ci_low > 0
        ('reproduced', True)
    """
    effect, low, high = paired_bootstrap(scale * (np.asarray(a, np.float64) - np.asarray(b, np.float64)), groups, seed=seed)
    sign = expected_sign if expected_sign is not None else (paper_effect or 0.0)
    return Claim(effect, low, high, paper_effect, verdict(low, high, sign) if sign else "inconclusive")
