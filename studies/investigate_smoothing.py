"""Smooth the crops' boxes along each track? Scored on the simulated `val` split only (the
paper experiment's `test` split is never looked at here).

Pseudo-labelling is offline, so a detection's box can be estimated from its whole track, past
and future, not only from the past as the tracker's filter does: ``pseudo-label --crop-box
smoothed`` fits the centre and heading by a straight line in time over 3 frames either side
and takes the track's median size (``ssda_core.embedding.pseudo_labels.smooth_track_boxes``; no labels
needed). It prints each kind of box's mean error against the truth. This trains the weakly
and self regimes on crops cut from the tracker's boxes (``track``, the default of
studies/investigate_crop_box.py) and from the smoothed ones, beside the untrained network, in
the quick profile's world (25 sequences x 100 frames, seed 0) and training (6 epochs x 30
batches of 32 triplets, lr 1e-3, widths 64-128-256, CAC weighting and hard negatives,
BatchNorm frozen, anchors from tracks of at least 3), six seeds.

    .venv/bin/python studies/investigate_smoothing.py [--out runs/cropbox-val]   (about 15 minutes)
"""

from __future__ import annotations

import dataclasses

from investigate_crop_box import crop_box_shards, train_truth_boxes
from val_study import PROFILE_25, open_study, print_table, profile_config, train_and_score

from ssda_core.embedding.train import TripletIndex


def main() -> None:
    p = dataclasses.replace(PROFILE_25, seeds=6)
    out, ds, val = open_study(__doc__, "runs/cropbox-val", p)
    truth_boxes = train_truth_boxes(ds)
    variants = [(f"{regime}, {crop_box} boxes", TripletIndex(crop_box_shards(out, ds, regime, crop_box, truth_boxes), 20, 10),
                 lambda seed: profile_config(p, seed))
                for regime in ("weakly", "self") for crop_box in ("track", "smoothed")]
    acc = train_and_score(out, val, p, variants)
    print_table(acc, len(val))


if __name__ == "__main__":
    main()
