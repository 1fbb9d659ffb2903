import numpy as np
import pytest

from ssda_core.evaluation.claims import (
    DIFFERENCE_VERDICTS,
    EQUALITY_VERDICTS,
    VERDICTS,
    Claim,
    claim,
    judge,
    paired_bootstrap,
    signed,
)


def test_signed_never_prints_minus_zero():
    assert signed(-0.001) == "+0.00" and signed(-0.006) == "-0.01" and signed(1.234) == "+1.23"


def _claim(effect: float, se: float, paper: float | None, kind: str = "difference", margin: float | None = None,
           dof: float = 14.0):
    """A claim of known effect and standard error (6 seeds, 12 groups), its raw 95 % interval from them."""
    from scipy.stats import t

    half = float(t.ppf(0.975, dof)) * se
    return Claim(effect, effect - half, effect + half, paper, "", se, dof, float("nan"), 6, 12, kind=kind, margin=margin)


def test_the_verdict_table_combines_the_zero_and_the_size_test():
    """Issue 43: each word from the two tests' answers (a family of one: no correction)."""
    def word(effect, se, paper):
        return judge({"c": _claim(effect, se, paper)})["c"].verdict

    assert word(3.6, 1.0, 3.6) == "reproduced"  # an effect, and the paper's in the raw interval
    assert word(11.34, 1.94, 3.6) == "larger than the paper"  # 2 Hz self vs random-init
    assert word(2.0, 0.3, 4.0) == "smaller than the paper"
    assert word(-2.0, 0.5, 1.0) == "opposite"
    assert word(0.3, 0.8, 1.6) == "inconclusive"  # holds zero and the paper's effect
    assert word(-0.66, 0.37, 1.3) == "no effect found"  # holds zero, the paper's effect rejected
    assert word(-3.0, 0.3, -1.0) == "larger than the paper" and word(-0.6, 0.1, -1.0) == "smaller than the paper"
    assert word(1.0, 1.0, None) == "no paper claim"
    assert set(DIFFERENCE_VERDICTS.values()) | set(EQUALITY_VERDICTS.values()) <= set(VERDICTS)


def test_a_size_rejected_raw_but_not_after_correction_is_unclear_never_reproduced():
    """Issue 43: the Holm-widened interval made "reproduced" easier (10 Hz oracle / weakly / self vs
    random-init had raw intervals above the paper's effect). Agreement is read from the raw
    interval; a rejection the correction takes back leaves the size unclear."""
    family = {f"other {k}": _claim(1.0, 1.0, 1.0) for k in range(15)}  # 15 claims of the paper's size
    family["10 Hz self vs random-init"] = _claim(11.75, 2.77, 3.6, dof=11.1)  # raw [+5.66, +17.84] above +3.6
    judged = judge(family)["10 Hz self vs random-init"]
    assert judged.p_size < 0.05 <= judged.p_size_adjusted
    assert judged.verdict == "same sign, size unclear"
    assert judge({"alone": family["10 Hz self vs random-init"]})["alone"].verdict == "larger than the paper"


def test_the_same_numbers_give_the_same_word_in_any_run():
    """A family's verdicts depend on nothing but the claims' numbers and the family."""
    family = {f"c{k}": _claim(0.5 * k, 1.0, 2.0) for k in range(8)}
    first = judge(family)
    again = judge(dict(reversed(list(family.items()))))
    assert all(first[n].verdict == again[n].verdict and first[n].p_adjusted == again[n].p_adjusted for n in family)
    assert judge(first) == first  # judging judged claims changes nothing


def test_claims_of_equality_are_decided_by_equivalence():
    """Issue 43: "self is on a par with the oracle" can be shown (TOST) or refuted, never
    "reproduced" by an interval that merely holds zero."""
    def word(effect, se):
        return judge({"c": _claim(effect, se, -0.5, kind="equality", margin=0.8)})["c"].verdict

    assert word(0.1, 0.2) == "equivalent"
    assert word(0.27, 0.42) == "inconclusive"  # 10 Hz self vs oracle: its 90 % interval reaches past +0.8
    assert word(-3.36, 0.5) == "not equivalent"
    assert word(0.0, 5.0) == "inconclusive"  # a wide interval holding zero decides nothing
    rng = np.random.default_rng(0)
    b = (rng.random((3, 60)) < 0.5).astype(float)
    assert claim(b, b[::-1], np.arange(60) // 5, paper_effect=0.0, margin=1.0).kind == "equality"  # paper 0: equality
    with pytest.raises(ValueError, match="needs a positive margin"):
        judge({"c": _claim(0.1, 0.2, 0.0, kind="equality")})


def test_one_seed_one_group_or_zero_width_is_not_decidable():
    """Issues 31 and 43: claim([[50.01]], [[50.0]]) gave a zero-width interval and "reproduced";
    a constant difference over seeds and groups (se 0, p 0) gave "larger than the paper"."""
    assert claim([[50.01]], [[50.0]], np.array([0]), paper_effect=0.01, scale=1.0).verdict == "not decidable at this size"
    rng = np.random.default_rng(0)
    one_seed = claim(rng.random((1, 50)) < 0.7, rng.random((1, 50)) < 0.4, np.arange(50) // 5, paper_effect=30.0)
    assert one_seed.seeds == 1 and one_seed.verdict == "not decidable at this size"
    one_group = claim(rng.random((3, 50)) < 0.7, rng.random((3, 50)) < 0.4, np.zeros(50), paper_effect=30.0)
    assert one_group.groups == 1 and one_group.verdict == "not decidable at this size"
    a, b = np.ones((3, 40)), np.zeros((3, 40))
    b[:, ::4] = 1  # a right in every choice, b in a quarter: 75 points on every resample
    c = claim(a, b, np.repeat(np.arange(10), 4), paper_effect=3.0)
    assert c.effect == pytest.approx(75.0) and c.ci_low == pytest.approx(c.ci_high) and c.se == 0.0
    assert c.verdict == "not decidable at this size" and not c.decidable


def test_holm_decides_the_zero_test_as_the_adjusted_p_values():
    """Holm over a family: each corrected interval holds zero exactly when the claim's Holm-adjusted
    p-value is at least 0.05 (checked against the adjusted p-values computed here by hand); it is
    never narrower than the raw one; claims without a paper effect are in no family."""
    rng = np.random.default_rng(3)
    claims = {}
    for k, true in enumerate([0.0, 0.02, 0.04, 0.06, 0.1, 0.2] * 3):
        b = (rng.random((3, 240)) < 0.5).astype(float)
        a = np.where(rng.random((3, 240)) < true, 1.0, b)
        claims[f"c{k}"] = claim(a, b, np.arange(240) // 4, paper_effect=2.0, seed=k)
    claims["unstated"] = claim(a, b, np.arange(240) // 4, paper_effect=None)
    corrected = judge(claims)
    assert corrected["unstated"].verdict == "no paper claim" and corrected["unstated"].p_adjusted is None
    # The claims of no true effect here are a == b exactly: zero width, in no family.
    family = sorted((c.p_value, n) for n, c in claims.items() if n != "unstated" and c.decidable)
    assert 0 < len(family) < len(claims) - 1
    m, running = len(family), 0.0
    for rank, (p, name) in enumerate(family):
        running = max(running, min(1.0, (m - rank) * p))
        c = corrected[name]
        assert c.p_adjusted == pytest.approx(running)
        assert c.ci_low_corrected <= c.ci_low + 1e-9 and c.ci_high_corrected >= c.ci_high - 1e-9
        holds_zero = c.ci_low_corrected <= 0 <= c.ci_high_corrected
        assert holds_zero == (running >= 0.05), (name, p, running)
    raw_decided = sum(not (c.ci_low <= 0 <= c.ci_high) for p, n in family for c in [claims[n]])
    holm_decided = sum(corrected[n].p_adjusted < 0.05 for p, n in family)
    assert holm_decided <= raw_decided  # the correction never decides more
    assert all(corrected[n].p_adjusted >= claims[n].p_value for _, n in family)
    assert any(corrected[n].p_adjusted > claims[n].p_value for _, n in family)


def _experiment(rng, true_points: float, n_seeds: int = 5, n_seq: int = 12, tracks_per_seq: int = 8, per_track: int = 6):
    """Paired SOT scores of two arms whose true difference is ``true_points`` (as the sequence
    coverage test below simulates them: seeds, sequences and tracks each vary); (a, b, groups)."""
    track_of = np.repeat(np.arange(n_seq * tracks_per_seq), per_track)
    seq_of = track_of // tracks_per_seq
    seq_effect = rng.normal(0, 0.02, n_seq)[seq_of]
    base = rng.normal(0, 0.12, n_seq * tracks_per_seq)[track_of]
    seed_effect = rng.normal(0, 0.01, (n_seeds, 1))
    a = rng.random((n_seeds, len(track_of))) < 0.5 + base + true_points / 100 + seq_effect + seed_effect
    b = rng.random((n_seeds, len(track_of))) < 0.5 + base
    return a.astype(float), b.astype(float), seq_of


# What the false rates may be: 5 % plus two simulation standard errors of 400 experiments.
RUNS, BOUND = 400, 0.05 + 2 * np.sqrt(0.05 * 0.95 / 400)


def test_false_verdicts_of_the_size_and_zero_tests_stay_under_5_percent():
    """Issue 43 (simulated, as the clustering test below): where the true effect is the paper's,
    "larger" / "smaller than the paper" comes out at most 5 % of the time; where it is zero, a
    verdict that claims an effect (reproduced, larger, smaller, same sign, opposite) at most 5 %;
    and the size test is not vacuous: where the effect is twice the paper's, "larger" comes out
    often. Measured rates in docs/embedding.md ("How to read each word")."""
    rng = np.random.default_rng(7)
    claims_an_effect = {"reproduced", "larger than the paper", "smaller than the paper", "same sign, size unclear", "opposite"}
    false_size = false_effect = larger = 0
    for k in range(RUNS):
        a, b, groups = _experiment(rng, 3.0)
        false_size += claim(a, b, groups, 3.0, n_boot=400, seed=k).verdict in ("larger than the paper", "smaller than the paper")
        a, b, groups = _experiment(rng, 0.0)
        false_effect += claim(a, b, groups, 3.0, n_boot=400, seed=k).verdict in claims_an_effect
        a, b, groups = _experiment(rng, 6.0)
        larger += claim(a, b, groups, 3.0, n_boot=400, seed=k).verdict == "larger than the paper"
    print(f"false larger/smaller {false_size / RUNS:.3f}, false effect {false_effect / RUNS:.3f}, larger at 2x {larger / RUNS:.3f}")
    assert false_size / RUNS <= BOUND, false_size / RUNS
    assert false_effect / RUNS <= BOUND, false_effect / RUNS
    assert larger / RUNS > 0.2, larger / RUNS


def test_false_equivalence_at_the_margin_stays_under_5_percent():
    """Issue 43: where the true effect is at the margin (+-5 points here, three standard errors), TOST calls the arms
    equivalent at most 5 % of the time; where it is zero it does most of the time: the test
    decides, it is not merely strict. Measured rates in docs/embedding.md."""
    rng = np.random.default_rng(8)
    at_margin = at_zero = 0
    for k in range(RUNS):
        a, b, groups = _experiment(rng, 5.0 if k % 2 else -5.0)
        at_margin += claim(a, b, groups, 0.0, margin=5.0, n_boot=400, seed=k).verdict == "equivalent"
        a, b, groups = _experiment(rng, 0.0)
        at_zero += claim(a, b, groups, 0.0, margin=5.0, n_boot=400, seed=k).verdict == "equivalent"
    print(f"equivalent at the margin {at_margin / RUNS:.3f}, at zero {at_zero / RUNS:.3f}")
    assert at_margin / RUNS <= BOUND, at_margin / RUNS
    assert at_zero / RUNS > 0.5, at_zero / RUNS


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


def test_the_docs_table_of_words_is_the_codes():
    """docs/embedding.md's verdict table ("How to read each word") is DIFFERENCE_VERDICTS, row by row."""
    from pathlib import Path

    text = (Path(__file__).parents[3] / "docs" / "embedding.md").read_text()
    table = text[text.index("| effect found? | size | verdict |"):].split("\n\n")[0].splitlines()[2:]
    rows = {}
    for line in table:
        zero, size, word = (cell.strip().strip("*") for cell in line.strip("|").split("|"))
        for s in (("agrees", "beyond", "short", "unclear") if size == "any" else (size,)):
            rows[(zero, s)] = word
    assert rows == DIFFERENCE_VERDICTS


def _tracking_population(rng, m):
    """m simulated sequences as error curves' makings: tracks with a score, true positives,
    false positives and ID switches (skewed: a few sequences hold many), and the share of its
    switches appearance fixes (varies by sequence)."""
    out = []
    for _ in range(m):
        n = int(rng.integers(3, 15))
        real = rng.random(n) < 0.7
        score = np.where(real, rng.beta(5, 2, n), rng.beta(2, 5, n))
        tp = np.where(real, rng.integers(5, 60, n), 0)
        fp = np.where(real, rng.integers(0, 5, n), rng.integers(3, 30, n))
        ids = np.where(real, rng.poisson(rng.gamma(1.0, 1.5), n), 0).astype(float)
        order = np.argsort(-score)
        out.append((score[order], tp[order], fp[order], ids[order], int(tp.sum() + rng.integers(0, 40)),
                    float(np.clip(rng.normal(0.3, 0.25), -0.2, 1.0)), np.repeat(score, tp)))
    return out


def _pooled(seqs, fix=None):
    """The sequences' PooledCurves, the appearance arm's where ``fix`` (its seed's shift) is given."""
    from ssda_core.evaluation.kitti_mot import ErrorCurve, PooledCurves

    curves = []
    for score, tp, fp, ids, n_gt, share, tp_scores in seqs:
        kept_ids = ids if fix is None else ids * (1.0 - share - fix)
        errors = n_gt - np.cumsum(tp) + np.cumsum(fp) + np.cumsum(kept_ids)
        curves.append(ErrorCurve(score, errors, n_gt, tp_scores, n_gt))
    return PooledCurves(curves)


def test_pooled_amota_intervals_resampling_sequences_cover_the_population_effect():
    """The tracking claims' interval (:func:`resampled_interval`: whole sequences resampled and
    AMOTA pooled again, seeds' spread added): 12 test sequences drawn from 3,000 simulated ones,
    3 seeds, appearance fixing a sequence-dependent share of the ID switches. The truth is the
    effect on the whole population pooled. Measured: 88.5 % of these 200 cover it (89.5 % of
    400 drawn from 4,000; a jackknife over sequences instead of the bootstrap 89.3 %; 91 % with
    24 sequences): the sequences' skew leaves a t interval over a dozen of them a few points
    short of 95 %, which docs/embedding.md states."""
    from ssda_core.evaluation.claims import resampled_interval

    rng = np.random.default_rng(0)
    population = _tracking_population(rng, 3000)
    truth = _pooled(population, 0.0).amota()["AMOTA"] - _pooled(population).amota()["AMOTA"]
    covered, n = 0, 200
    for k in range(n):
        sample = [population[i] for i in rng.choice(len(population), 12, replace=False)]
        base, apps = _pooled(sample), [_pooled(sample, u) for u in rng.normal(0, 0.1, 3)]

        def effects(w, base=base, apps=apps):
            reference = base.amota(w)["AMOTA"]
            return np.array([a.amota(w)["AMOTA"] - reference for a in apps])

        i = resampled_interval(effects, 12, n_boot=100, seed=k)
        covered += i.low <= truth <= i.high
    print(f"pooled AMOTA coverage {covered / n:.3f}")
    assert 0.84 <= covered / n <= 0.98, covered / n
