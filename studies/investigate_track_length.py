"""Train only from long tracks? Scored on the simulated `val` split only (the paper
experiment's `test` split is never looked at here).

In the self regime most of the tracker's short tracks are the simulated detector's false
positives (placed on random clutter points each frame, so not the same thing from frame to
frame) and its long tracks are cars: ``min_track_length`` takes anchors and positives only
from tracks of at least that many detections (no labels needed) while every detection stays
a possible negative. This trains the three regimes with a few lengths beside the untrained
network, in the quick profile's world (25 sequences x 100 frames, seed 0) and training (6
epochs x 30 batches of 32 triplets, lr 1e-3, widths 64-128-256, CAC weighting and hard
negatives, BatchNorm frozen), two seeds.

    .venv/bin/python studies/investigate_track_length.py [--out runs/tracklen-val]   (about 20 minutes)
"""

from __future__ import annotations

from val_study import (
    PROFILE_25,
    open_study,
    print_table,
    profile_config,
    train_and_score,
    usable_truth,
)

from ssda_core.embedding.pseudo_labels import load_pseudo_labels, write_pseudo_labels
from ssda_core.embedding.train import TripletIndex
from ssda_core.pipelines.paper import REGIMES

LENGTHS = {"oracle": (1, 6), "weakly": (1, 6), "self": (1, 3, 6, 11)}


def main() -> None:
    out, ds, val = open_study(__doc__, "runs/tracklen-val", PROFILE_25)
    p = PROFILE_25
    indexes = {}
    for regime, lengths in LENGTHS.items():
        folder = out / "pseudo" / regime
        if not (folder / "pseudo.json").exists():
            write_pseudo_labels(ds, *REGIMES[regime], folder, "train", ("Car",), overwrite=True, crop_box="detection")
        shards = load_pseudo_labels(folder)[1]
        truth = usable_truth(shards)
        for length in lengths:
            index = indexes[(regime, length)] = TripletIndex(shards, 20, 10, min_track_length=length)
            print(f"{regime}, min track length {length}: {len(index.anchors)} anchors, "
                  f"{100 * (truth[index.anchors] < 0).mean():.1f} % matching no truth object", flush=True)
    variants = [(f"{regime}, min track length {length}", index,
                 lambda seed, length=length: profile_config(p, seed, min_track_length=length))
                for (regime, length), index in indexes.items()]
    acc = train_and_score(out, val, p, variants)
    print_table(acc, len(val))


if __name__ == "__main__":
    main()
