"""Where does the self-supervised regime lose to the weakly supervised one? A diagnosis on the
simulated `val` split, with labels used to build the training sets (analysis only: neither
variant is a method; the paper experiment's `test` split is never looked at here).

The two regimes differ in their boxes (the detector's, through the tracker, against the
truth's), in the views they hold (the detector misses 13 % of the truth views with at least
20 points) and in false positives (the earlier studies found that neither purer anchors,
smoother boxes nor filled gaps close the gap). Two hybrids take one difference away each:

- self with truth boxes: every self row that matches a truth object has its crop re-cut
  from that truth box (false positives keep theirs);
- weakly on self's views: the weakly regime's rows, only for the truth views that the self
  regime also holds;
- and two halves of the first: truth boxes but the self regime's own height and centre z, and
  truth boxes but its own x, y, yaw, length and width.

If the first reaches weakly, the boxes are what costs; if the second falls to self, the
missed views are. Quick profile's world (25 sequences x 100 frames, seed 0) and training (6
epochs x 30 batches of 32 triplets, lr 1e-3, widths 64-128-256, CAC weighting and hard
negatives, BatchNorm frozen, anchors from tracks of at least 3), six seeds.

    .venv/bin/python studies/investigate_self_gap.py [--out runs/cropbox-val]   (about 20 minutes)
"""

from __future__ import annotations

import dataclasses

import numpy as np
from investigate_crop_box import crop_box_shards, train_truth_boxes
from val_study import (
    MIN_POINTS,
    PROFILE_25,
    open_study,
    print_table,
    profile_config,
    train_and_score,
    truth_views,
)

from ssda_core.data.geometry import crop_and_align
from ssda_core.embedding.train import TripletIndex

VERTICAL, HORIZONTAL = (2, 6), (0, 1, 3, 4, 5)  # z, h; x, y, yaw, l, w


def with_truth_boxes(shards: list[dict], ds, truth_boxes: dict, keep: tuple[int, ...] = ()) -> list[dict]:
    """``shards`` with each truth-matched row's crop re-cut from its truth box, but for the
    box parameters ``keep`` (indices into (x, y, z, yaw, l, w, h)) kept as they were (analysis
    only)."""
    sequences = {s.name: s for s in ds.sequences("train")}
    out = []
    for sh in shards:
        sh = {k: (np.array(v) if k != "sequence" else v) for k, v in sh.items()}
        rng = np.random.default_rng(0)
        for f in np.unique(sh["frame"][sh["truth"] >= 0]):
            points = sequences[sh["sequence"]][int(f)].points[:, :3]
            for i in np.nonzero((sh["frame"] == f) & (sh["truth"] >= 0))[0]:
                box = truth_boxes[(sh["sequence"], int(f), int(sh["truth"][i]))].copy()
                box[list(keep)] = sh["boxes"][i][list(keep)]
                crop = crop_and_align(points, box, rng=rng)
                sh["crops"][i], sh["n_raw"][i], sh["boxes"][i] = crop.points, crop.n_raw, box
        out.append(sh)
    return out


def on_views_of(shards: list[dict], other: list[dict]) -> list[dict]:
    """The rows of ``shards`` whose (truth object, frame) is a usable truth-matched row of
    ``other`` (analysis only)."""
    views = truth_views(other, MIN_POINTS)
    out = []
    for sh in shards:
        keep = np.array([(sh["sequence"], t, f) in views for t, f in zip(sh["truth"], sh["frame"])], bool)
        out.append({k: v if k == "sequence" else np.asarray(v)[keep] for k, v in sh.items()})
    return out


def main() -> None:
    p = dataclasses.replace(PROFILE_25, seeds=6)
    out, ds, val = open_study(__doc__, "runs/cropbox-val", p)
    truth_boxes = train_truth_boxes(ds)
    weakly = crop_box_shards(out, ds, "weakly", "track", truth_boxes)
    self_ = crop_box_shards(out, ds, "self", "track", truth_boxes)
    assert [s["sequence"] for s in weakly] == [s["sequence"] for s in self_]
    hybrids = {"self with truth boxes": with_truth_boxes(self_, ds, truth_boxes), "weakly on self's views": on_views_of(weakly, self_),
               "self with truth boxes but its own z, h": with_truth_boxes(self_, ds, truth_boxes, VERTICAL),
               "self with truth boxes but its own x, y, yaw, l, w": with_truth_boxes(self_, ds, truth_boxes, HORIZONTAL)}
    for name, shards in hybrids.items():
        usable = sum(int((s["n_raw"] >= MIN_POINTS).sum()) for s in shards)
        print(f"{name}: {usable} usable rows", flush=True)
    variants = [(name, TripletIndex(shards, MIN_POINTS, 10), lambda seed: profile_config(p, seed)) for name, shards in hybrids.items()]
    print_table(train_and_score(out, val, p, variants), len(val))


if __name__ == "__main__":
    main()
