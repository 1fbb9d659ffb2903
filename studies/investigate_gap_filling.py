"""Fill the frames a track coasted through? Scored on the simulated `val` split only (the paper
experiment's `test` split is never looked at here).

The simulated detector misses views that the truth boxes of the weakly supervised regime
keep: on the quick world's train split the self-supervised pseudo-labels hold 86.6 % of the
truth views with at least 20 points that the weakly supervised ones hold. Where a track
misses a frame and then goes on, the object was there: ``pseudo_label_sequence(...,
fill_gaps=True)`` added a row for each such frame, its box interpolated between the detections
either side (``interpolate_track_gaps``; no labels needed). Most tracks with gaps are
chains of false positives, so a second variant fills only the tracks whose mean detection
score is at least 4 (the threshold of studies/investigate_crop_box.py, from the detector
model, not from val). This prints how many truth views each variant holds and how many filled
rows match no truth object, then trains the self-supervised regime on each, beside the
untrained network, in the
quick profile's world (25 sequences x 100 frames, seed 0) and training (6 epochs x 30 batches
of 32 triplets, lr 1e-3, widths 64-128-256, CAC weighting and hard negatives, BatchNorm
frozen, anchors from tracks of at least 3), six seeds.

    .venv/bin/python studies/investigate_gap_filling.py [--out runs/cropbox-val]   (about 10 minutes)

Not kept, and the gap filling has since left the library (``fill_gaps`` was its only user). The
study runs on the last commit that has it, c8f5f0e:

    git worktree add ../ssda-c8f5f0e c8f5f0e
    cd ../ssda-c8f5f0e && "$OLDPWD/.venv/bin/python" studies/investigate_gap_filling.py
"""

from __future__ import annotations

import dataclasses

import numpy as np
from investigate_crop_box import MIN_TRACK_SCORE
from val_study import (
    MIN_POINTS,
    PROFILE_25,
    open_study,
    print_table,
    profile_config,
    train_and_score,
    truth_views,
)

from ssda_core.embedding.pseudo_labels import load_pseudo_labels, write_pseudo_labels
from ssda_core.embedding.train import TripletIndex
from ssda_core.pipelines.paper import REGIMES

VARIANTS = {"": (False, None), ", gaps filled": (True, None), f", gaps of tracks scoring >= {MIN_TRACK_SCORE:g} filled": (True, MIN_TRACK_SCORE)}


def shards_of(out, ds, regime: str, fill_gaps: bool, min_track_score: float | None = None) -> list[dict]:
    """The regime's train-split shards (crops from the tracker's boxes), with or without the
    filled rows, under OUT/pseudo/ (written once)."""
    name = f"{regime}-track" + ("-filled" if fill_gaps else "") + (f"-score{min_track_score:g}" if min_track_score is not None else "")
    folder = out / "pseudo" / name
    if not (folder / "pseudo.json").exists():
        write_pseudo_labels(ds, *REGIMES[regime], folder, "train", ("Car",), overwrite=True, crop_box="track", fill_gaps=fill_gaps,
                            fill_min_track_score=min_track_score)
    return load_pseudo_labels(folder)[1]


def main() -> None:
    p = dataclasses.replace(PROFILE_25, seeds=6)
    out, ds, val = open_study(__doc__, "runs/cropbox-val", p)
    weakly = truth_views(shards_of(out, ds, "weakly", False))
    variants = []
    for suffix, (fill, min_score) in VARIANTS.items():
        shards = shards_of(out, ds, "self", fill, min_score)
        filled = np.concatenate([s.get("interpolated", np.zeros(len(s["track"]), bool))[s["n_raw"] >= MIN_POINTS] for s in shards])
        no_truth = np.concatenate([s["truth"][s["n_raw"] >= MIN_POINTS] < 0 for s in shards])
        print(f"self{suffix}: {len(truth_views(shards) & weakly)} of the weakly regime's {len(weakly)} usable truth views; "
              f"{filled.sum()} usable filled rows, {(filled & no_truth).sum()} of them matching no truth object", flush=True)
        variants.append((f"self, track boxes{suffix}", TripletIndex(shards, MIN_POINTS, 10),
                         lambda seed: profile_config(p, seed)))
    print_table(train_and_score(out, val, p, variants), len(val))


if __name__ == "__main__":
    main()
