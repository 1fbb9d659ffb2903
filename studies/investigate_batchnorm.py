"""Does training the embedding beat an untrained network, with BatchNorm statistics updated
from the training batches or kept at their evaluation values? Scored on the simulated `val`
split only (the paper experiment's `test` split is never looked at here).

Same world and training as `ssda-viz experiment paper --profile quick` had then (12 sequences x 120
frames, seed 0; 3 epochs x 30 batches of 32 triplets, lr 1e-3, widths 64-128-256, CAC
weighting and hard negatives), oracle and self regimes, two seeds.

    .venv/bin/python studies/investigate_batchnorm.py [--out runs/bn-val]   (about 6 minutes)
"""

from __future__ import annotations

from val_study import PROFILE, open_study, print_table, profile_config, train_and_score

from ssda_core.embedding.pseudo_labels import load_pseudo_labels, write_pseudo_labels
from ssda_core.embedding.train import TripletIndex
from ssda_core.pipelines.paper import REGIMES


def main() -> None:
    out, ds, val = open_study(__doc__, "runs/bn-val")
    p = PROFILE
    shards = {}
    for regime in ("oracle", "self"):
        folder = out / "pseudo" / regime
        if not folder.exists():
            write_pseudo_labels(ds, *REGIMES[regime], folder, "train", ("Car",), overwrite=True, crop_box="detection")
        shards[regime] = TripletIndex(load_pseudo_labels(folder)[1], 20, 10, min_track_length=1)
    variants = [(f"{regime}, BatchNorm {batchnorm}", index,
                 lambda seed, freeze=freeze: profile_config(p, seed, epochs=3, freeze_batchnorm=freeze, min_track_length=1))
                for batchnorm, freeze in (("updated", False), ("frozen", True)) for regime, index in shards.items()]
    acc = train_and_score(out, val, p, variants)
    print_table(acc, len(val))


if __name__ == "__main__":
    main()
