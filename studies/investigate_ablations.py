"""Do uncertainty weighting and hard negative mining help the self-supervised regime, with its
default (RTS-smoothed) crops? Scored on the simulated `val` split only (the paper experiment's
`test` split is never looked at here), over six seeds, where the test run has two.

Trains the self regime with each of Table 2's four ablations (CAC weighting on or off, the
hardest or a random negative), beside the untrained network, in the quick profile's world (25
sequences x 100 frames, seed 0) and training (6 epochs x 30 batches of 32 triplets, lr 1e-3,
widths 64-128-256, BatchNorm frozen, anchors from tracks of at least 3). It also prints the
share of anchor-positive pairs whose two rows match different truth objects (or none), and
their mean CAC against the right pairs' (analysis only).

    .venv/bin/python studies/investigate_ablations.py [--out runs/cropbox-val]   (about 17 minutes)
"""

from __future__ import annotations

import dataclasses

import numpy as np
from investigate_crop_box import crop_box_shards, train_truth_boxes
from val_study import (
    PROFILE_25,
    open_study,
    print_table,
    profile_config,
    train_and_score,
    usable_truth,
)

from ssda_core.embedding.train import TripletIndex
from ssda_core.pipelines.paper import ABLATIONS


def main() -> None:
    p = dataclasses.replace(PROFILE_25, seeds=6)
    out, ds, val = open_study(__doc__, "runs/cropbox-val", p)
    shards = crop_box_shards(out, ds, "self", "rts", train_truth_boxes(ds))
    index = TripletIndex(shards, 20, 10)
    truth = usable_truth(shards)
    pairs = [(a, q) for a in index.anchors for q in index.positives[a]]
    a, q = np.array(pairs).T
    wrong = (truth[a] != truth[q]) | (truth[a] < 0)
    cac = index.cac(a, q)
    print(f"anchor-positive pairs: {len(a)}, {100 * wrong.mean():.1f} % wrong; mean CAC wrong {cac[wrong].mean():.3f}, "
          f"right {cac[~wrong].mean():.3f}", flush=True)
    variants = [(f"self, rts boxes, {name}", index, lambda seed, u=unc, h=hard: profile_config(p, seed, uncertainty=u, hard_negatives=h))
                for name, (unc, hard) in ABLATIONS.items()]
    print_table(train_and_score(out, val, p, variants), len(val))


if __name__ == "__main__":
    main()
