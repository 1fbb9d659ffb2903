import numpy as np
import pytest

from ssda_core.data.geometry import (
    bev_corners,
    box_corners,
    crop_and_align,
    fold_angle_half_pi,
    iou3d_matrix,
    point_box_labels,
    points_in_boxes,
    points_in_boxes_index,
    wrap_angle,
)


def test_wrap_angle_range():
    a = np.linspace(-20, 20, 1001)
    w = wrap_angle(a)
    assert np.all(w >= -np.pi) and np.all(w < np.pi)
    assert np.allclose(np.cos(w), np.cos(a)) and np.allclose(np.sin(w), np.sin(a))
    assert wrap_angle(np.pi) == pytest.approx(-np.pi)


def test_fold_half_pi_treats_flip_as_same_box():
    assert fold_angle_half_pi(np.pi) == pytest.approx(0.0, abs=1e-12)
    assert fold_angle_half_pi(np.pi + 0.1) == pytest.approx(0.1)
    assert fold_angle_half_pi(-np.pi / 2 - 0.1) == pytest.approx(np.pi / 2 - 0.1)


def test_corners_of_rotated_box():
    box = np.array([1.0, 2.0, 3.0, np.pi / 2, 4.0, 2.0, 1.0])
    c = box_corners(box[None])[0]
    # Length axis now along +y: front-left corner (+l/2, +w/2) -> (1 - 1, 2 + 2, 2.5).
    assert np.allclose(c[0], [0.0, 4.0, 2.5])
    assert np.allclose(c.mean(0), box[:3])
    assert np.allclose(c[:, 2].max() - c[:, 2].min(), 1.0)


def test_points_in_boxes_matches_bruteforce():
    rng = np.random.default_rng(1)
    pts = rng.uniform(-10, 10, (5000, 4))
    boxes = np.c_[rng.uniform(-8, 8, (20, 3)), rng.uniform(-np.pi, np.pi, 20), rng.uniform(0.5, 5, (20, 3))]
    mask = points_in_boxes(pts, boxes)
    for m, b in enumerate(boxes):
        c, s = np.cos(b[3]), np.sin(b[3])
        d = pts[:, :3] - b[:3]
        lx, ly = c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]
        ref = (np.abs(lx) <= b[4] / 2) & (np.abs(ly) <= b[5] / 2) & (np.abs(d[:, 2]) <= b[6] / 2)
        assert np.array_equal(mask[m], ref)
    assert mask.any()


def _inside_bruteforce(pts, boxes):
    out = []
    for b in boxes:
        c, s = np.cos(b[3]), np.sin(b[3])
        d = pts[:, :3].astype(np.float64) - b[:3]
        lx, ly = c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]
        out.append(np.nonzero((np.abs(lx) <= b[4] / 2) & (np.abs(ly) <= b[5] / 2) & (np.abs(d[:, 2]) <= b[6] / 2))[0])
    return out


@pytest.mark.parametrize("n_boxes", [1, 6, 40])
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_points_in_boxes_index_prefilters_are_exact(dtype, n_boxes):
    """The pre-filters (per-box x scan for few boxes, bird's-eye grid for many) only drop
    points: exact on face points, boxes 2 km apart (coarse grid), NaN points and points far
    outside every box."""
    rng = np.random.default_rng(3)
    boxes = np.c_[rng.uniform(-30, 30, (40, 3)), rng.uniform(-np.pi, np.pi, 40), rng.uniform(0.3, 6, (40, 3))]
    boxes[0, :3] = [2000.0, -1500.0, 0.0]
    boxes[:, 2] = rng.uniform(-2, 2, 40)
    pts = rng.uniform(-40, 40, (20000, 4))
    pts[:, 2] = rng.uniform(-3, 3, 20000)
    for k in range(40):  # points exactly on a face of an axis-aligned copy of box k
        b = boxes[k]
        pts[k] = [b[0] + b[4] / 2, b[1], b[2], 0.0]
        boxes[k, 3] = 0.0 if k % 2 else boxes[k, 3]
    pts[40:60, :3] = boxes[0, :3] + rng.uniform(-1, 1, (20, 3))
    pts[60] = np.nan
    pts = pts.astype(dtype)
    boxes = boxes[:n_boxes]
    got = points_in_boxes_index(pts, boxes)
    assert len(got) == n_boxes
    for g, ref in zip(got, _inside_bruteforce(pts, boxes)):
        np.testing.assert_array_equal(g, ref)
    assert sum(len(g) for g in got) > 5 * n_boxes and len(got[0]) > 0
    assert [len(g) for g in points_in_boxes_index(pts[:0], boxes)] == [0] * n_boxes
    assert points_in_boxes_index(pts, boxes[:0]) == []

    # One label per point, the last box containing it: the same membership, compiled.
    labels = point_box_labels(pts, boxes)
    expected = np.full(len(pts), -1)
    for k, idx in enumerate(got):
        expected[idx] = k
    np.testing.assert_array_equal(labels, expected)
    assert labels[60] == -1  # NaN
    assert len(point_box_labels(pts[:0], boxes)) == 0
    np.testing.assert_array_equal(point_box_labels(pts, boxes[:0]), -np.ones(len(pts)))


def test_point_box_labels_overlaps_and_bad_shape():
    boxes = np.array([[0, 0, 0, 0, 4, 4, 4], [1, 0, 0, 0.3, 2, 2, 2], [30, 0, 0, 0, 1, 1, 1]], float)
    pts = np.array([[-1.5, 0, 0], [1, 0, 0], [30, 0.4, 0.4], [30, 0.6, 0], [5, 5, 5]], np.float32)
    np.testing.assert_array_equal(point_box_labels(pts, boxes), [0, 1, 2, -1, -1])
    with pytest.raises(ValueError, match="points must be"):
        point_box_labels(pts[:, :2], boxes)


def test_iou_identity_disjoint_and_known_overlap():
    a = np.array([[0, 0, 0, 0.3, 4, 2, 1.5]], float)
    assert iou3d_matrix(a, a)[0, 0] == pytest.approx(1.0)
    far = a.copy()
    far[0, 0] = 50
    assert iou3d_matrix(a, far)[0, 0] == 0.0
    # Axis-aligned unit cubes shifted by half in x: inter 0.5, union 1.5.
    u = np.array([[0, 0, 0, 0, 1, 1, 1.0]])
    v = np.array([[0.5, 0, 0, 0, 1, 1, 1.0]])
    assert iou3d_matrix(u, v)[0, 0] == pytest.approx(1 / 3)
    # Shift in z by half: same.
    w = np.array([[0, 0, 0.5, 0, 1, 1, 1.0]])
    assert iou3d_matrix(u, w)[0, 0] == pytest.approx(1 / 3)
    # A square rotated by 45 degrees inside a bigger one: area ratio.
    r = np.array([[0, 0, 0, np.pi / 4, 1, 1, 1.0]])
    big = np.array([[0, 0, 0, 0, 2, 2, 1.0]])
    assert iou3d_matrix(r, big)[0, 0] == pytest.approx(1 / 4)


def _shapely_iou3d(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Reference: BEV polygons intersected by shapely (GEOS) times the height overlap."""
    shapely = pytest.importorskip("shapely")
    ii, jj = np.meshgrid(range(len(a)), range(len(b)), indexing="ij")
    ii, jj = ii.ravel(), jj.ravel()
    area = shapely.area(shapely.intersection(shapely.polygons(bev_corners(a)[ii]), shapely.polygons(bev_corners(b)[jj])))
    z = np.clip(np.minimum(a[ii, 2] + a[ii, 6] / 2, b[jj, 2] + b[jj, 6] / 2) - np.maximum(a[ii, 2] - a[ii, 6] / 2, b[jj, 2] - b[jj, 6] / 2), 0, None)
    inter = area * z
    vol = lambda x: x[:, 4] * x[:, 5] * x[:, 6]  # noqa: E731
    return (inter / (vol(a)[ii] + vol(b)[jj] - inter)).reshape(len(a), len(b))


def test_iou_matrix_equals_shapely_reference():
    rng = np.random.default_rng(2)
    a = np.c_[rng.uniform(-3, 3, (60, 3)), rng.uniform(-3, 3, 60), rng.uniform(0.3, 4, (60, 3))]
    b = np.c_[rng.uniform(-3, 3, (50, 3)), rng.uniform(-3, 3, 50), rng.uniform(0.3, 4, (50, 3))]
    # Edge cases: the same box, its 180-degree twin, a shared edge, a box nested inside,
    # a corner just touching, a thin sliver crossing.
    base = np.array([1.0, 2.0, 0.0, 0.4, 4.0, 2.0, 1.5])
    special = np.array([
        base,
        base + [0, 0, 0, np.pi, 0, 0, 0],
        base + [4.0 * np.cos(0.4), 4.0 * np.sin(0.4), 0, 0, 0, 0, 0],
        base * [1, 1, 1, 1, 0.5, 0.5, 0.5],
        [1 + 2.0 * np.cos(0.4) - np.sin(0.4) + 0.5, 2 + 2.0 * np.sin(0.4) + np.cos(0.4) + 0.5, 0, 0.4 + np.pi / 4, 1, 1, 1.5],
        [1.0, 2.0, 0.0, 0.4 + np.pi / 2, 10.0, 0.01, 1.5],
    ])
    a, b = np.r_[a, special], np.r_[b, special]
    m = iou3d_matrix(a, b)
    np.testing.assert_allclose(m, _shapely_iou3d(a, b), rtol=1e-9, atol=1e-12)
    assert (m > 0).sum() > 100
    assert m[-6, -6] == pytest.approx(1.0) and m[-6, -5] == pytest.approx(1.0)
    assert m[-6, -4] == pytest.approx(0.0, abs=1e-12)  # sharing an edge: no volume in common
    assert m[-6, -3] == pytest.approx(1 / 8)


def _scene(rng):
    pts = np.c_[rng.normal(0, 0.6, (400, 3)) * [2, 0.8, 0.6] + [10, 5, 0], rng.uniform(0, 1, 400)]
    clutter = np.c_[rng.uniform(-30, 30, (2000, 3)), rng.uniform(0, 1, 2000)]
    return np.r_[pts, clutter], np.array([10.0, 5.0, 0.0, 0.4, 4.5, 1.8, 1.6])


def test_crop_and_align_is_invariant_to_moving_the_scene():
    rng = np.random.default_rng(3)
    pts, box = _scene(rng)
    base = crop_and_align(pts, box, rng=np.random.default_rng(7))
    assert not base.empty and base.points.shape == (150, 4)
    for yaw, shift in [(0.7, [3, -2, 1]), (-2.5, [-40, 12, -0.5]), (np.pi, [0, 0, 0])]:
        c, s = np.cos(yaw), np.sin(yaw)
        rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
        moved = pts.copy()
        moved[:, :3] = pts[:, :3] @ rot.T + shift
        mbox = box.copy()
        mbox[:3] = rot @ box[:3] + shift
        mbox[3] = wrap_angle(box[3] + yaw)
        crop = crop_and_align(moved, mbox, rng=np.random.default_rng(7))
        assert crop.n_raw == base.n_raw
        assert np.allclose(crop.points, base.points, atol=1e-4)


def test_crop_resampling_and_empty():
    rng = np.random.default_rng(4)
    box = np.array([0, 0, 0, 0, 2, 2, 2.0])
    few = np.c_[rng.uniform(-0.5, 0.5, (40, 3)), np.zeros(40)]
    crop = crop_and_align(few, box, n_points=150, rng=rng)
    assert crop.n_raw == 40 and crop.points.shape == (150, 4)
    # All 40 points appear (tiled 3 times), plus 30 distinct extras.
    uniq, counts = np.unique(crop.points[:, :3].round(6), axis=0, return_counts=True)
    assert len(uniq) == 40 and sorted(set(counts)) == [3, 4] and (counts == 4).sum() == 30
    many = np.c_[rng.uniform(-0.5, 0.5, (500, 3)), np.zeros(500)]
    crop = crop_and_align(many, box, n_points=150, rng=rng)
    assert len(np.unique(crop.points[:, :3].round(6), axis=0)) == 150  # without replacement
    empty = crop_and_align(np.c_[rng.uniform(5, 6, (50, 3)), np.zeros(50)], box)
    assert empty.empty and empty.n_raw == 0


def test_crop_margin_enlarges_box():
    box = np.array([0, 0, 0, 0, 2, 2, 2.0])
    pts = np.array([[1.05, 0, 0, 0], [0, 0, 0, 0]], float)
    assert crop_and_align(pts, box, margin=1.0).n_raw == 1
    assert crop_and_align(pts, box, margin=1.1).n_raw == 2
