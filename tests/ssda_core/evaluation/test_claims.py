import numpy as np
import pytest

from ssda_core.evaluation.claims import claim, paired_bootstrap, signed, verdict


def test_signed_never_prints_minus_zero():
    assert signed(-0.001) == "+0.00" and signed(-0.006) == "-0.01" and signed(1.234) == "+1.23"


def test_verdict_reads_the_interval_against_the_papers_sign():
    assert verdict(0.5, 2.0, +1) == "reproduced"
    assert verdict(-2.0, -0.5, +1) == "refuted"
    assert verdict(-2.0, -0.5, -1) == "reproduced"
    assert verdict(-0.5, 2.0, +1) == "inconclusive"


def test_a_constant_difference_has_a_zero_width_interval():
    a = np.ones((3, 40))
    b = np.zeros((3, 40))
    b[:, ::4] = 1  # a right in every choice, b in a quarter: 75 points on every resample
    c = claim(a, b, np.repeat(np.arange(10), 4), paper_effect=3.0)
    assert c.effect == pytest.approx(75.0) and c.ci_low == pytest.approx(75.0) and c.ci_high == pytest.approx(75.0)
    assert c.verdict == "reproduced"


@pytest.mark.parametrize("seed_sd", [0.02, 0.06])
def test_interval_covers_the_true_effect_about_95_percent_of_the_time(seed_sd):
    """Seeds and tracks both vary: a seed shifts an arm by N(0, seed_sd), a track is easy or hard.
    Over 300 simulated experiments with a true effect of 1 point the 95 % interval must cover
    it in 88-98.5 % of them (measured: 93.7 % with seed_sd 0.02, 89.7 % with 0.06, where 5 seeds
    carry most of the variance; the pigeonhole bootstrap covered 100 %), and be wider than the
    naive per-choice interval."""
    rng = np.random.default_rng(0)
    covered, widths, naive = 0, [], []
    n_seeds, n_tracks, per_track, true = 5, 40, 6, 0.01
    groups = np.repeat(np.arange(n_tracks), per_track)
    for _ in range(300):
        track_effect = rng.normal(0, 0.15, n_tracks)[groups]  # a track is easy or hard for a
        seed_effect = rng.normal(0, seed_sd, (n_seeds, 1))
        p = np.clip(0.5 + true + track_effect + seed_effect, 0, 1)
        a = rng.random((n_seeds, len(groups))) < p
        b = rng.random((n_seeds, len(groups))) < np.clip(0.5 + track_effect, 0, 1)
        effect, low, high = paired_bootstrap(100 * (a.astype(float) - b), groups, n_boot=400, seed=int(rng.integers(1 << 30)))
        covered += low <= 100 * true <= high
        widths.append(high - low)
        d = 100 * (a.astype(float) - b).ravel()
        naive.append(2 * 1.96 * d.std() / np.sqrt(len(d)))
    assert 0.88 <= covered / 300 <= 0.985
    assert np.mean(widths) > np.mean(naive)


def test_bad_shapes_are_refused():
    with pytest.raises(ValueError, match="seeds, choices"):
        paired_bootstrap(np.zeros(5), np.arange(5))
