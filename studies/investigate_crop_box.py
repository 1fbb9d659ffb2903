"""Cut the self regime's crops from the tracker's boxes? Scored on the simulated `val` split
only (the paper experiment's `test` split is never looked at here).

The self regime's crops were cut from the simulated detector's boxes, which carry its noise
(mean error on this world's train split: centre 0.17 m, length 0.22 m, yaw 2.6 degrees) while
the SOT candidates are truth boxes. The tracker's box after the update (``pseudo-label
--crop-box track``) is closer to the truth (centre 0.14 m, length 0.07 m, yaw 1.7 degrees); a
detection flipped by 180 degrees stays flipped in it (the tracker turns the track to the
measurement's heading before the update: 3.4 % of the boxes either way); no labels needed.
It prints these.

This trains the weakly and self regimes on crops of each kind, beside the untrained network,
and two uses of the detector's score on the self regime's track-box crops: anchors only from
tracks whose mean detection score is at least 4 (every detection still a negative), and those
tracks dropped altogether. 4 lies between the Car false positives' mean score (1.7) and the
most occluded true detections' (6.7) in the detector model fitted on KITTI `train`; the script
prints the anchors' share matching no truth object. All in the quick profile's world (25
sequences x 100 frames, seed 0) and training (6 epochs x 30 batches of 32 triplets, lr 1e-3,
widths 64-128-256, CAC weighting and hard negatives, BatchNorm frozen, anchors from tracks of
at least 3), three seeds.

    .venv/bin/python studies/investigate_crop_box.py [--out runs/cropbox-val]   (about 15 minutes; 25 in a slow hour)
"""

from __future__ import annotations

import dataclasses

import numpy as np
from val_study import (
    PROFILE_25,
    open_study,
    print_table,
    profile_config,
    train_and_score,
    usable_truth,
)

from ssda_core.data.geometry import fold_angle_half_pi, wrap_angle
from ssda_core.embedding.pseudo_labels import load_pseudo_labels, write_pseudo_labels
from ssda_core.embedding.train import TripletIndex
from ssda_core.evaluation.kitti_mot import track_mean_score
from ssda_core.pipelines.paper import REGIMES


def matched_truth_boxes(shards: list[dict], truth_boxes: dict) -> tuple[np.ndarray, np.ndarray]:
    """(boxes (M, 7), their truth boxes (M, 7)) of the rows that match a truth object (analysis
    only)."""
    pairs = [(box, truth_boxes[(sh["sequence"], int(frame), int(truth))]) for sh in shards
             for box, frame, truth in zip(sh["boxes"], sh["frame"], sh["truth"]) if truth >= 0]
    return np.array([b for b, _ in pairs]).reshape(-1, 7), np.array([g for _, g in pairs]).reshape(-1, 7)


def box_errors(shards: list[dict], truth_boxes: dict) -> str:
    """Mean centre, length and yaw error of the crops' boxes against their truth boxes (analysis
    only), and the share flipped by more than 90 degrees."""
    boxes, truth = matched_truth_boxes(shards, truth_boxes)
    dyaw = boxes[:, 3] - truth[:, 3]
    centre, length = np.hypot(*(boxes[:, :2] - truth[:, :2]).T), np.abs(boxes[:, 4] - truth[:, 4])
    return (f"centre {centre.mean():.3f} m, length {length.mean():.3f} m, yaw {np.degrees(np.abs(fold_angle_half_pi(dyaw)).mean()):.2f} deg, "
            f"{100 * (np.abs(wrap_angle(dyaw)) > np.pi / 2).mean():.2f} % flipped")


def train_truth_boxes(ds) -> dict:
    """(sequence, frame, truth id) -> truth box (7,) over the train split (analysis only)."""
    return {(seq.name, f, int(t)): b for seq in ds.sequences("train") for f in range(seq.num_frames)
            for t, b in zip(seq[f].gt.track_ids, seq[f].gt.params)}


def crop_box_shards(out, ds, regime: str, crop_box: str, truth_boxes: dict) -> list[dict]:
    """The regime's train-split shards with crops from ``crop_box`` boxes, under
    OUT/pseudo/<regime>-<crop_box> (written once); prints their boxes' errors."""
    folder = out / "pseudo" / f"{regime}-{crop_box}"
    if not (folder / "pseudo.json").exists():
        write_pseudo_labels(ds, *REGIMES[regime], folder, "train", ("Car",), overwrite=True, crop_box=crop_box)
    shards = load_pseudo_labels(folder)[1]
    print(f"{regime}, crops from the {crop_box} boxes: {box_errors(shards, truth_boxes)}", flush=True)
    return shards


MIN_TRACK_SCORE = 4.0


def score_variants(shards: list[dict]) -> list[tuple[str, TripletIndex, np.ndarray]]:
    """The two uses of the track's mean score (see the module doc): (name, index, its rows' truth)."""
    # A study only, not kept: the index's anchors are narrowed from outside.
    anchors_only = TripletIndex(shards, 20, 10)
    usable_score = np.concatenate([track_mean_score(s["track"], s["score"])[s["n_raw"] >= 20] for s in shards])
    anchors_only.anchors = anchors_only.anchors[usable_score[anchors_only.anchors] >= MIN_TRACK_SCORE]
    kept = []
    for s in shards:
        keep = track_mean_score(s["track"], s["score"]) >= MIN_TRACK_SCORE
        kept.append({key: value if key == "sequence" else value[keep] for key, value in s.items()})
    return [(f"self, track boxes, anchors of tracks scoring >= {MIN_TRACK_SCORE:g}", anchors_only, usable_truth(shards)),
            (f"self, track boxes, tracks scoring < {MIN_TRACK_SCORE:g} dropped", TripletIndex(kept, 20, 10), usable_truth(kept))]


def main() -> None:
    p = dataclasses.replace(PROFILE_25, seeds=3)
    out, ds, val = open_study(__doc__, "runs/cropbox-val", p)
    truth_boxes = train_truth_boxes(ds)
    variants = []
    for regime in ("weakly", "self"):
        for crop_box in ("detection", "track"):
            shards = crop_box_shards(out, ds, regime, crop_box, truth_boxes)
            variants.append((f"{regime}, {crop_box} boxes", TripletIndex(shards, 20, 10), usable_truth(shards)))
            if (regime, crop_box) == ("self", "track"):
                variants += score_variants(shards)
    for name, index, truth in variants:
        print(f"{name}: {len(index.anchors)} anchors, {100 * (truth[index.anchors] < 0).mean():.1f} % matching no truth object")
    acc = train_and_score(out, val, p, [(name, index, lambda seed: profile_config(p, seed)) for name, index, _ in variants])
    print_table(acc, len(val))


if __name__ == "__main__":
    main()
