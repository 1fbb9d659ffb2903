"""Cut the self regime's crops from Kalman-smoothed boxes? Scored on the simulated `val` split
only (the paper experiment's `test` split is never looked at here).

studies/investigate_self_gap.py found where the self-supervised regime loses to the weakly
supervised one on val: in its boxes' x, y, yaw, length and width (its crops re-cut from the
truth boxes close the gap; missed views and false positives cost little). The line fit of
``--crop-box smoothed`` lowered the typical error but added a heavy tail, and did not help.
``--crop-box rts`` runs the tracker's own Kalman filter over each whole track and smooths it
backwards (Rauch-Tung-Striebel; ``ssda_core.embedding.pseudo_labels.rts_smooth_track_boxes``; no labels
needed). This prints each kind of box's errors against the truth (longitudinal and lateral in
the truth box's frame; analysis only), then trains the self regime on crops from the
tracker's boxes and from the RTS-smoothed ones, and the weakly supervised regime (truth boxes
as detections, tracker associations) on the same two kinds, beside the untrained network,
in the quick profile's world (25 sequences x 100 frames, seed 0) and training (6 epochs x 30
batches of 32 triplets, lr 1e-3, widths 64-128-256, CAC weighting and hard negatives,
BatchNorm frozen, anchors from tracks of at least 3), six seeds.

    .venv/bin/python studies/investigate_rts.py [--out runs/cropbox-val]   (about 17 minutes)
"""

from __future__ import annotations

import dataclasses

import numpy as np
from investigate_crop_box import crop_box_shards, matched_truth_boxes, train_truth_boxes
from val_study import PROFILE_25, open_study, print_table, profile_config, train_and_score

from ssda_core.data.geometry import fold_angle_half_pi
from ssda_core.embedding.train import TripletIndex

NAMES = ("longitudinal", "lateral", "z", "yaw", "length", "width", "height")


def signed_errors(shards: list[dict], truth_boxes: dict) -> np.ndarray:
    """(M, 7) box-minus-truth of the truth-matched rows: centre in the truth box's frame, yaw
    folded (analysis only)."""
    boxes, truth = matched_truth_boxes(shards, truth_boxes)
    d = boxes - truth
    c, s = np.cos(truth[:, 3]), np.sin(truth[:, 3])
    return np.c_[c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], d[:, 2], fold_angle_half_pi(d[:, 3]), d[:, 4:]]


def main() -> None:
    p = dataclasses.replace(PROFILE_25, seeds=6)
    out, ds, val = open_study(__doc__, "runs/cropbox-val", p)
    truth_boxes = train_truth_boxes(ds)
    variants = []
    for crop_box in ("detection", "track", "smoothed", "rts"):
        shards = crop_box_shards(out, ds, "self", crop_box, truth_boxes)
        e = signed_errors(shards, truth_boxes)
        rms = np.sqrt((e ** 2).mean(0))
        rms[3] = np.degrees(rms[3])
        print(f"  rms ({', '.join(NAMES)}; m, yaw in deg): {np.array2string(rms, precision=3)}; "
              f"|longitudinal| median {np.median(np.abs(e[:, 0])):.3f} m, 99th percentile {np.percentile(np.abs(e[:, 0]), 99):.3f} m", flush=True)
        if crop_box in ("track", "rts"):
            variants.append((f"self, {crop_box} boxes", TripletIndex(shards, 20, 10), lambda seed: profile_config(p, seed)))
    for crop_box in ("track", "rts"):
        shards = crop_box_shards(out, ds, "weakly", crop_box, truth_boxes)
        variants.append((f"weakly, {crop_box} boxes", TripletIndex(shards, 20, 10), lambda seed: profile_config(p, seed)))
    print_table(train_and_score(out, val, p, variants), len(val))


if __name__ == "__main__":
    main()
