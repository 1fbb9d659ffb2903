import json

import numpy as np
import pytest
from conftest import cli

from ssda_core.evaluation import VERDICTS, judge
from ssda_core.pipelines.published import render_block
from ssda_core.pipelines.uncertainty import ARMS, DETECTORS, reading, uncertainty_claims


def _choices(gain_geometric: float, gain_simulated: float, seeds=6, sequences=12, per=60, seed=0):
    """Paired test choices where CAC adds ``gain_*`` to the probability of a right choice over
    no weighting, with a per-sequence difficulty shared by every arm (the clustering)."""
    rng = np.random.default_rng(seed)
    base = np.repeat(rng.uniform(0.3, 0.7, sequences), per)
    out = {"random-init": [rng.random(base.size) < base - 0.1 for _ in range(seeds)]}
    for det, gain in (("geometric", gain_geometric), ("simulated", gain_simulated)):
        for arm in ARMS:
            p = base + (gain if arm != "no weighting" else 0.0)
            out[f"{det}/{arm}"] = [rng.random(base.size) < p for _ in range(seeds)]
    return out, np.repeat(np.arange(sequences), per)


def test_the_difference_of_gains_is_found_where_it_is_and_not_where_it_is_not():
    choices, groups = _choices(gain_geometric=0.2, gain_simulated=0.0)
    claims = judge(uncertainty_claims(choices, groups), family="all")
    diff = claims["CAC's gain: geometric minus simulated"]
    assert diff.paper_effect is None and diff.verdict == "no paper claim"
    assert reading(diff) == "positive" and 5 < diff.effect < 25
    # Corrected over the experiment's own questions: every decidable row has a wider interval.
    assert diff.ci_low_corrected < diff.ci_low and diff.ci_high_corrected > diff.ci_high
    assert reading(claims["CAC vs no weighting (geometric)"]) == "positive"

    same, groups = _choices(gain_geometric=0.0, gain_simulated=0.0, seed=3)
    claims = judge(uncertainty_claims(same, groups), family="all")
    assert reading(claims["CAC's gain: geometric minus simulated"]) == "holds zero"
    # The paper's effect of CAC on top of hard negatives (self regime): +1.1 points.
    assert claims["CAC vs no weighting (simulated)"].verdict in VERDICTS
    assert claims["CAC vs no weighting (simulated)"].paper_effect == 1.1


def test_judge_refuses_an_unknown_family():
    choices, groups = _choices(0.0, 0.0)
    with pytest.raises(ValueError, match="family"):
        judge(uncertainty_claims(choices, groups), family="some")


@pytest.mark.slow
def test_experiment_uncertainty_smoke_trains_every_arm_on_both_detectors(tmp_path):
    out = tmp_path / "unc"
    r = cli("experiment", "uncertainty", "--profile", "smoke", "--seeds", "2", "--precision", "fp32", "--out", out)
    assert r.returncode == 0, r.stderr
    results = json.loads((out / "results.json").read_text())
    assert results["kind"] == "uncertainty-by-detector" and results["seeds"] == 2
    assert set(results["accuracy"]) == {"random-init"} | {f"{d}/{a}" for d in DETECTORS for a in ARMS}
    for row in results["accuracy"].values():
        assert 0 <= row["accuracy"] <= 100
    # Both detectors' pseudo-labels made and analysed against the truth (for analysis only).
    assert set(results["pseudo_labels"]) == set(DETECTORS)
    assert results["pseudo_labels"]["geometric"]["detections"] > 0
    assert results["detection"]["frames"] == 3 * 10
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == sorted(
        f"{d}-{a.replace(' ', '-')}-seed{s}.pt" for d in DETECTORS for a in ARMS for s in (0, 1))
    for name, c in results["claims"].items():
        assert c["ci_low"] <= c["effect"] <= c["ci_high"] and c["verdict"] in VERDICTS, name
        assert c["reading"] in ("positive", "negative", "holds zero", "not decidable at this size")
    assert results["provenance"]["command"].startswith("ssda-viz experiment uncertainty --profile smoke --seeds 2")
    # The published blocks are what results.md holds.
    md = (out / "results.md").read_text()
    for block in ("uncertainty-accuracy", "uncertainty-claims", "uncertainty-pseudo-labels", "provenance"):
        assert render_block(results, block) in md
    assert "| geometric |" in md and "CAC's gain: geometric minus simulated" in md
    # An unknown profile: one line, exit 2, nothing written.
    bad = cli("experiment", "uncertainty", "--profile", "huge", "--out", tmp_path / "bad")
    assert bad.returncode == 2 and "Traceback" not in bad.stderr and not (tmp_path / "bad").exists()
