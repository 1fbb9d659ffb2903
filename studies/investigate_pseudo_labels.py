"""Which self-supervised pseudo-labels and how much training? Scored on the simulated `val`
split only (the paper experiment's `test` split is never looked at here).

More than half of the simulated detector's Car detections match no truth object (its false
positives; the tracker links them into tracks of their own), and they score lower than the
true ones. This trains the self regime on detections above a score threshold (``min_score``,
applied before tracking; no labels needed) and the oracle and self regimes for the quick
profile's 3 epochs and for 6, beside the untrained network.

Same world and training otherwise as `ssda-viz experiment paper --profile quick` had then (12
sequences x 120 frames, seed 0; 30 batches of 32 triplets an epoch, lr 1e-3, widths
64-128-256, CAC weighting and hard negatives, BatchNorm frozen), two seeds.

    .venv/bin/python studies/investigate_pseudo_labels.py [--out runs/pseudo-val]   (about 15 minutes)
"""

from __future__ import annotations

from val_study import PROFILE, open_study, print_table, profile_config, train_and_score

from ssda_core.embedding.pseudo_labels import load_pseudo_labels, write_pseudo_labels
from ssda_core.embedding.train import TripletIndex
from ssda_core.pipelines.paper import REGIMES

# (regime, min_score, epochs)
RUNS = [("oracle", None, 3), ("oracle", None, 6), ("self", None, 3), ("self", 2.0, 3), ("self", 4.0, 3), ("self", 6.0, 3),
        ("self", None, 6), ("self", 4.0, 6)]


def main() -> None:
    out, ds, val = open_study(__doc__, "runs/pseudo-val")
    p = PROFILE
    indexes = {}
    for regime, min_score in sorted({(r, s) for r, s, _ in RUNS}, key=str):
        folder = out / "pseudo" / f"{regime}-{min_score}"
        if not (folder / "pseudo.json").exists():
            write_pseudo_labels(ds, *REGIMES[regime], folder, "train", ("Car",), overwrite=True, min_score=min_score, crop_box="detection")
        shards = load_pseudo_labels(folder)[1]
        n = sum(len(s["track"]) for s in shards)
        false = sum(int((s["truth"] < 0).sum()) for s in shards)
        print(f"{regime}, min score {min_score}: {n} detections, {100 * false / n:.1f} % matching no truth object", flush=True)
        indexes[(regime, min_score)] = TripletIndex(shards, 20, 10, min_track_length=1)
    variants = [(f"{regime}, min score {min_score}, {epochs} epochs", indexes[(regime, min_score)],
                 lambda seed, epochs=epochs: profile_config(p, seed, epochs=epochs, min_track_length=1))
                for regime, min_score, epochs in RUNS]
    acc = train_and_score(out, val, p, variants)
    print_table(acc, len(val))


if __name__ == "__main__":
    main()
