import numpy as np
import pytest

from ssda_core.evaluation.claims import claim, holm, paired_bootstrap, signed, verdict


def test_signed_never_prints_minus_zero():
    assert signed(-0.001) == "+0.00" and signed(-0.006) == "-0.01" and signed(1.234) == "+1.23"


def test_the_verdict_weighs_the_size_of_the_effect():
    """Issue 31: "reproduced" means the interval excludes zero on the paper's side and holds the
    paper's effect; the README's standard-profile intervals read as the issue says they should."""
    assert verdict(+9.17, +17.31, 3.60) == "larger than the paper"  # self vs random-init: +13.24, 3.7x the paper's
    assert verdict(-1.15, +1.36, 1.70) == "no effect found"  # uncertainty alone (self): excludes the paper's +1.70
    assert verdict(-0.04, +0.20, 0.70) == "no effect found"  # appearance AMOTA: excludes the paper's +0.70
    assert verdict(-2.52, +0.44, -0.50) == "inconclusive"  # self vs oracle: holds 0 and the paper's -0.50
    assert verdict(+0.36, +5.50, 1.60) == "reproduced"
    assert verdict(+0.10, +0.90, 1.60) == "smaller than the paper"
    assert verdict(-3.0, -2.0, -1.0) == "larger than the paper" and verdict(-0.9, -0.2, -1.0) == "smaller than the paper"
    assert verdict(-2.0, -0.5, +1.0) == "opposite" and verdict(0.5, 2.0, -1.0) == "opposite"
    assert verdict(-0.5, 0.5, 0.0) == "reproduced" and verdict(0.2, 0.5, 0.0) == "larger than the paper"
    assert verdict(0.5, 2.0, None) == "no paper claim" and verdict(0.5, 2.0, 1.0, decidable=False) == "not decidable at this size"


def test_one_seed_or_one_group_is_not_decidable():
    """Issue 31: claim([[50.01]], [[50.0]]) gave a zero-width interval and "reproduced"."""
    assert claim([[50.01]], [[50.0]], np.array([0]), paper_effect=0.01, scale=1.0).verdict == "not decidable at this size"
    rng = np.random.default_rng(0)
    one_seed = claim(rng.random((1, 50)) < 0.7, rng.random((1, 50)) < 0.4, np.arange(50) // 5, paper_effect=30.0)
    assert one_seed.seeds == 1 and one_seed.verdict == "not decidable at this size"
    one_group = claim(rng.random((3, 50)) < 0.7, rng.random((3, 50)) < 0.4, np.zeros(50), paper_effect=30.0)
    assert one_group.groups == 1 and one_group.verdict == "not decidable at this size"


def test_holm_widens_the_intervals_and_decides_as_the_adjusted_p_values():
    """Holm over a family: each corrected interval holds zero exactly when the claim's Holm-adjusted
    p-value is at least 0.05 (checked against the adjusted p-values computed here by hand); it is
    never narrower than the raw one; claims without a paper effect are left as they are."""
    rng = np.random.default_rng(3)
    claims = {}
    for k, true in enumerate([0.0, 0.02, 0.04, 0.06, 0.1, 0.2] * 3):
        b = (rng.random((3, 240)) < 0.5).astype(float)
        a = np.where(rng.random((3, 240)) < true, 1.0, b)
        claims[f"c{k}"] = claim(a, b, np.arange(240) // 4, paper_effect=2.0, seed=k)
    claims["unstated"] = claim(a, b, np.arange(240) // 4, paper_effect=None)
    corrected = holm(claims)
    assert corrected["unstated"] == claims["unstated"] and corrected["unstated"].verdict == "no paper claim"
    family = sorted((c.p_value, n) for n, c in claims.items() if n != "unstated")
    m, running = len(family), 0.0
    for rank, (p, name) in enumerate(family):
        running = max(running, min(1.0, (m - rank) * p))
        c = corrected[name]
        assert c.ci_low_corrected <= c.ci_low + 1e-9 and c.ci_high_corrected >= c.ci_high - 1e-9
        holds_zero = c.ci_low_corrected <= 0 <= c.ci_high_corrected
        assert holds_zero == (running >= 0.05), (name, p, running)
    raw_decided = sum(not (c.ci_low <= 0 <= c.ci_high) for n, c in claims.items() if n != "unstated")
    holm_decided = sum(not (c.ci_low_corrected <= 0 <= c.ci_high_corrected) for n, c in corrected.items() if n != "unstated")
    assert holm_decided < raw_decided  # the correction decides fewer


def test_a_constant_difference_has_a_zero_width_interval():
    a = np.ones((3, 40))
    b = np.zeros((3, 40))
    b[:, ::4] = 1  # a right in every choice, b in a quarter: 75 points on every resample
    c = claim(a, b, np.repeat(np.arange(10), 4), paper_effect=3.0)
    assert c.effect == pytest.approx(75.0) and c.ci_low == pytest.approx(75.0) and c.ci_high == pytest.approx(75.0)
    assert c.verdict == "larger than the paper" and c.p_value == 0.0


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


def test_intervals_over_sequences_cover_where_tracks_cluster_in_sequences():
    """Issue 31: test tracks are nested in test sequences, and an effect varies by sequence and
    by track. Simulated (1,000 experiments: 5 seeds, 12 sequences of 8 tracks of 6 choices; the
    true effect 2 points, a sequence's own effect N(0, 4 points), a track's N(0, 3)), the 95 %
    interval resampling whole sequences covers the truth 93-97 % of the time (measured 94.2 %,
    with the k / (k - 1) correction of the bootstrap variance; 92.75 % of 400 without it), while
    resampling tracks as if independent covers it under 90 % (87.6 %)."""
    from ssda_core.evaluation.claims import paired_interval

    rng = np.random.default_rng(0)
    n_seeds, n_seq, tracks_per_seq, per_track, true = 5, 12, 8, 6, 0.02
    track_of = np.repeat(np.arange(n_seq * tracks_per_seq), per_track)
    seq_of = track_of // tracks_per_seq
    covered = {"track": 0, "sequence": 0}
    n = 1000
    for _ in range(n):
        seq_effect = rng.normal(0, 0.04, n_seq)[seq_of]
        track_effect = rng.normal(0, 0.03, n_seq * tracks_per_seq)[track_of]
        base = rng.normal(0, 0.15, n_seq * tracks_per_seq)[track_of]  # a track is easy or hard
        seed_effect = rng.normal(0, 0.02, (n_seeds, 1))
        a = rng.random((n_seeds, len(track_of))) < np.clip(0.5 + base + true + seq_effect + track_effect + seed_effect, 0, 1)
        b = rng.random((n_seeds, len(track_of))) < np.clip(0.5 + base, 0, 1)
        d = 100 * (a.astype(float) - b)
        for name, groups in (("track", track_of), ("sequence", seq_of)):
            i = paired_interval(d, groups, n_boot=400, seed=int(rng.integers(1 << 30)))
            covered[name] += i.low <= 100 * true <= i.high
    assert 0.93 <= covered["sequence"] / n <= 0.97, covered
    assert covered["track"] / n < 0.90, covered


def test_bad_shapes_are_refused():
    with pytest.raises(ValueError, match="seeds, choices"):
        paired_bootstrap(np.zeros(5), np.arange(5))
