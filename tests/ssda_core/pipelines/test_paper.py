import json

import numpy as np
import pytest
from conftest import cli

from ssda_core.pipelines.paper import pseudo_label_errors


def testpseudo_label_errors_by_the_one_judgement():
    """Track 1: truth 5, 5, 6 (correct, an ID switch); track 2: truth -1, -1 (a false positive
    carried on); track 3: truth 7, -1 (object to false positive). Frames out of order on purpose."""
    shard = {
        "track": np.array([1, 2, 1, 3, 1, 2, 3]),
        "frame": np.array([2, 0, 0, 4, 1, 1, 5]),
        "truth": np.array([6, -1, 5, 7, 5, -1, -1]),
        "ac": np.array([0.4, 1.0, 1.0, 1.0, 0.9, 0.7, 0.6]),
    }
    got = pseudo_label_errors([shard])
    assert got["wrong_associations"] == 0.75
    assert got["id_switch"] == 0.25 and got["truth_to_fp"] == 0.25 and got["fp_to_fp"] == 0.25
    assert np.isclose(got["mean_ac_wrong"], np.mean([0.4, 0.7, 0.6])) and got["mean_ac_right"] == 0.9


@pytest.mark.slow
def test_experiment_paper_smoke_profile_writes_both_tables(tmp_path):
    r = cli("experiment", "paper", "--profile", "smoke", "--out", tmp_path / "exp")
    assert r.returncode == 0, r.stderr
    results = json.loads((tmp_path / "exp" / "results.json").read_text())
    # The world (the points near its boxes) is removed once read, unless --keep-world.
    assert not (tmp_path / "exp" / "data").exists() and results["world"]["points"] == "near-boxes"
    assert results["world"]["kept"] is False and "removing the simulated world" in r.stderr
    assert results["profile"] == "smoke" and results["seeds"] == 1
    assert set(results["table1"]) == {"oracle", "weakly", "self", "random-init", "random-choice"}
    for row in results["table1"].values():
        assert set(row) == {"accuracy", "accuracy_std", "accuracy_noise", "accuracy_noise_std"}
        assert 0 <= row["accuracy"] <= 100
    assert set(results["table2"]) == {"weakly", "self"}
    assert set(results["table2"]["weakly"]) == {"none", "uncertainty", "hard-negatives", "both"}
    # The oracle-weight ablation (issue 31), the self regime only: the bound on any weighting.
    assert set(results["table2"]["self"]) == {"none", "uncertainty", "hard-negatives", "both", "oracle-weights"}
    # Where and how it ran (issue 31): enough to repeat it and to know which machine it was.
    pv = results["provenance"]
    assert pv["seeds"] == [0] and pv["precision"] in ("fp32", "bf16") and pv["torch"] and pv["cpu"]
    assert pv["wall_seconds"] == results["seconds"] and (pv["commit"] is None or len(pv["commit"]) == 40)
    # Every claim: an effect inside its interval, the paper's effect where it gives one, a verdict.
    claims = results["claims"]
    assert {"self vs oracle", "self vs random-init (noise)", "uncertainty alone (self)",
            "hard negatives on top of uncertainty (weakly)"} <= set(claims)
    assert any(k.startswith("appearance in tracking: AMOTA") for k in claims)
    from ssda_core.evaluation import VERDICTS

    for name, c in claims.items():
        assert set(c) == {"effect", "ci_low", "ci_high", "paper_effect", "verdict", "se", "dof", "p_value", "seeds",
                          "groups", "ci_low_corrected", "ci_high_corrected", "kind", "margin", "p_adjusted", "p_size",
                          "p_size_adjusted", "p_equivalent", "p_equivalent_adjusted", "p_outside", "p_outside_adjusted"}
        assert c["kind"] == ("equality" if name.removesuffix(" (noise)") in ("self vs oracle", "weakly vs oracle") else "difference")
        assert c["ci_low"] <= c["effect"] <= c["ci_high"] and c["verdict"] in VERDICTS
        assert c["ci_low_corrected"] <= c["ci_low"] + 1e-9 and c["ci_high_corrected"] >= c["ci_high"] - 1e-9
        # The smoke profile trains one seed: no claim is decided at that size; rows the paper never
        # stated (the ablations with box noise) say so.
        assert c["verdict"] == ("no paper claim" if c["paper_effect"] is None else "not decidable at this size"), name
    assert claims["uncertainty alone (self) (noise)"]["verdict"] == "no paper claim"
    assert claims["self vs random-init"]["paper_effect"] == 3.6
    assert claims["oracle weights vs CAC (self)"]["verdict"] == "no paper claim"
    assert set(results["table3"]) >= {"motion", "motion + score", "motion + score + appearance", "per_sequence"}
    # One definition: a tracking claim's effect is the difference of Table 3's rows, AMOTA pooled
    # over the split as the paper's (re-pooled from each sequence's curve, the evaluation's own
    # pooled number to 1e-9); IDS claims on the per-sequence means beside them.
    t3 = results["table3"]
    for base in ("motion", "motion + score"):
        for m in ("AMOTA", "sAMOTA"):
            c = claims[f"appearance in tracking: {m} vs {base}"]
            assert c["effect"] == pytest.approx(t3["motion + score + appearance"][m] - t3[base][m], abs=1e-9), (m, base)
            assert c["groups"] == t3["test_sequences"]
        c = claims.get(f"appearance in tracking: IDS per sequence vs {base}")
        if c is not None:
            per = t3["per_sequence"]
            assert c["effect"] == pytest.approx(per["motion + score + appearance"]["IDS"] - per[base]["IDS"], abs=1e-9)
    md = (tmp_path / "exp" / "results.md").read_text()
    assert "Table 1" in md and "Table 2" in md and "42.9" in md and "Table 3" in md and "| verdict |" in md
    assert "| oracle weights |" in md and "--profile smoke --seeds 1 --precision" in md
    r = cli("experiment", "paper", "--profile", "huge", "--out", tmp_path / "x")
    assert r.returncode == 2 and "Invalid value for '--profile': 'huge' is not one of 'smoke', 'quick'" in r.stderr
    # One output policy: built aside and renamed (nothing partial left), a non-empty folder
    # refused without --overwrite and left as it was.
    assert sorted(p.name for p in tmp_path.iterdir()) == ["exp"]
    r = cli("experiment", "paper", "--profile", "smoke", "--out", tmp_path / "exp")
    assert r.returncode == 2 and "exists and is not empty (use --overwrite" in r.stderr
    assert json.loads((tmp_path / "exp" / "results.json").read_text())["profile"] == "smoke"
