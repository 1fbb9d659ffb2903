"""How much independent evidence each split of a simulated world holds for SOT accuracy: per
split, its Car tracks, their choices (frames where the track appears beside another Car) and
the number of equal tracks that much evidence is worth, (sum of choices)^2 / sum of squares
(a split whose choices sit in two long tracks is worth about two). Truth only; no model.

    .venv/bin/python studies/split_evidence.py DATA   (a folder written by ssda-viz simulate or experiment paper)
"""

from __future__ import annotations

import argparse

import numpy as np

from ssda_core.data.datasets import open_dataset


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data")
    ds = open_dataset(ap.parse_args().data)
    for split in ("train", "val", "test"):
        choices: dict[tuple[str, int], int] = {}
        for seq in ds.sequences(split):
            gt = seq.gt
            for f in range(seq.num_frames):
                ids = gt.track_ids[(gt.frames == f) & (gt.class_names == "Car")]
                if len(ids) >= 2:
                    for i in ids:
                        choices[(seq.name, int(i))] = choices.get((seq.name, int(i)), 0) + 1
        c = np.array(sorted(choices.values(), reverse=True), np.float64)
        equal = c.sum() ** 2 / (c ** 2).sum() if len(c) else 0.0
        share = c[:2].sum() / c.sum() if len(c) else 0.0
        print(f"{split}: {len(ds.sequences(split))} sequences, {len(c)} Car tracks, {int(c.sum())} track-frames beside another Car, "
              f"worth {equal:.1f} equal tracks; the two longest hold {100 * share:.0f} %")


if __name__ == "__main__":
    main()
