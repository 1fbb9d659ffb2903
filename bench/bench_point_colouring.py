"""The recording's per-sweep point work, compiled against the numpy it replaced, on a real
simulated sweep and its ground-truth boxes: the float32 xyz + packed height colours
(`xyz_and_height_colors` vs numpy's strided copy, clip, cast and gather), and the box each
point lies in (`point_box_labels` vs merging `points_in_boxes_index`'s per-box lists).

    .venv/bin/python bench/bench_point_colouring.py [--repeats 50]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from ssda_core.data.geometry import point_box_labels, points_in_boxes_index
from ssda_core.sim.world import SimConfig, SimulatedSequence
from ssda_viz.render import HEIGHT_LUT_RGBA, xyz_and_height_colors


def numpy_xyz_and_colours(points: np.ndarray):
    xyz = np.ascontiguousarray(points[:, :3], dtype=np.float32)
    k = np.clip((points[:, 2] + 2.0) * (255 / 4.0), 0, 255).astype(np.uint8)
    return xyz, HEIGHT_LUT_RGBA[k]


def merged_lists(points: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    labels = np.full(len(points), -1, np.int64)
    for k, idx in enumerate(points_in_boxes_index(points, boxes)):
        labels[idx] = k
    return labels


def best_ms(fn, repeats: int) -> float:
    fn()  # warm (numba's cache)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return 1000 * min(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=50)
    args = ap.parse_args()
    frame = SimulatedSequence(SimConfig(frames=1, actors=20), seed=0)[0]
    points, boxes = frame.points, frame.gt.params
    assert np.array_equal(point_box_labels(points, boxes), merged_lists(points, boxes))
    print(f"{len(points)} points, {len(boxes)} boxes, best of {args.repeats}:")
    for name, new, old in (
        ("xyz + height colours", lambda: xyz_and_height_colors(points), lambda: numpy_xyz_and_colours(points)),
        ("box of each point", lambda: point_box_labels(points, boxes), lambda: merged_lists(points, boxes)),
    ):
        t_new, t_old = best_ms(new, args.repeats), best_ms(old, args.repeats)
        print(f"  {name}: compiled {t_new:.2f} ms, numpy {t_old:.2f} ms ({t_old / t_new:.1f}x)")


if __name__ == "__main__":
    main()
