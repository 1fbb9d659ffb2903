"""3D box geometry in the library's one convention.

Frame: right-handed ego / LiDAR frame, x forward, y left, z up, metres.
Box: ``(x, y, z, yaw, l, w, h)``: (x, y, z) is the box centre, yaw the heading of the
box's length axis about +z in radians, wrapped to [-pi, pi); l along the heading,
w across it, h vertical. Arrays of boxes have shape (N, 7) in that column order.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

BOX_DIM = 7
X, Y, Z, YAW, L, W, H = range(BOX_DIM)


def wrap_angle(angle: np.ndarray | float) -> np.ndarray | float:
    """Wrap angles to [-pi, pi)."""
    return (np.asarray(angle) + np.pi) % (2.0 * np.pi) - np.pi


def fold_angle_half_pi(angle: np.ndarray | float) -> np.ndarray | float:
    """Fold angle differences to [-pi/2, pi/2): a box and its 180-degree twin are the same box."""
    return (np.asarray(angle) + np.pi / 2.0) % np.pi - np.pi / 2.0


def quaternion_rotation(q) -> np.ndarray:
    """(3, 3) rotation of a quaternion [w, x, y, z] (normalised first; it must have a direction)."""
    w, x, y, z = np.asarray(q, dtype=np.float64).reshape(4) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def rotation_z(yaw: np.ndarray) -> np.ndarray:
    """Rotation matrices about +z. yaw (...,) -> (..., 3, 3)."""
    yaw = np.asarray(yaw, dtype=np.float64)
    c, s = np.cos(yaw), np.sin(yaw)
    zeros, ones = np.zeros_like(yaw), np.ones_like(yaw)
    return np.stack(
        [np.stack([c, -s, zeros], -1), np.stack([s, c, zeros], -1), np.stack([zeros, zeros, ones], -1)],
        -2,
    )


def box_corners(boxes: np.ndarray) -> np.ndarray:
    """The eight corners of each box.

    Args:
        boxes: (N, 7) boxes (x, y, z, yaw, l, w, h), z at the box's centre.

    Returns:
        (N, 8, 3) corners: the four bottom ones counter-clockwise seen from above, starting at
        front-left, (+l/2, +w/2), (-l/2, +w/2), (-l/2, -w/2), (+l/2, -w/2) at z - h/2; then the
        same four at z + h/2.

    Example:
        >>> box_corners(np.array([[0, 0, 1, 0, 4, 2, 2]]))[0, [0, 6]]
        array([[ 2.,  1.,  0.],
               [-2., -1.,  2.]])
    """
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, BOX_DIM)
    sx = np.array([1, -1, -1, 1, 1, -1, -1, 1]) * 0.5
    sy = np.array([1, 1, -1, -1, 1, 1, -1, -1]) * 0.5
    sz = np.array([-1, -1, -1, -1, 1, 1, 1, 1]) * 0.5
    local = np.stack(
        [boxes[:, None, L] * sx, boxes[:, None, W] * sy, boxes[:, None, H] * sz], -1
    )  # (N, 8, 3)
    rot = rotation_z(boxes[:, YAW])  # (N, 3, 3)
    return np.einsum("nij,nkj->nki", rot, local) + boxes[:, None, :3]


def bev_corners(boxes: np.ndarray) -> np.ndarray:
    """Bird's-eye-view rectangle corners, counter-clockwise. (N, 7) -> (N, 4, 2)."""
    return box_corners(boxes)[:, :4, :2]


def to_box_frame(points: np.ndarray, box: np.ndarray) -> np.ndarray:
    """Express points (N, 3+) in a box's frame: translate to its centre, rotate by -yaw.

    Extra columns (intensity, ...) are kept unchanged.
    """
    out = np.array(points, dtype=np.float64, copy=True)
    c, s = np.cos(box[YAW]), np.sin(box[YAW])
    dx, dy = out[:, 0] - box[X], out[:, 1] - box[Y]
    out[:, 0] = c * dx + s * dy
    out[:, 1] = -s * dx + c * dy
    out[:, 2] = out[:, 2] - box[Z]
    return out


def points_in_boxes(points: np.ndarray, boxes: np.ndarray, margin: float = 1.0) -> np.ndarray:
    """Mask of points inside each box (boundary included). points (N, 3+), boxes (M, 7) -> (M, N) bool.

    ``margin`` scales every box's size first (1.1 = 10 % larger in l, w and h).
    See :func:`points_in_boxes_index` for the indices instead of a mask.
    """
    mask = np.zeros((len(np.asarray(boxes).reshape(-1, BOX_DIM)), len(points)), dtype=bool)
    for m, idx in enumerate(points_in_boxes_index(points, boxes, margin)):
        mask[m, idx] = True
    return mask


_FEW_BOXES = 6  # up to this many boxes, a pass over x per box is cheaper than the grid


def points_in_boxes_index(points: np.ndarray, boxes: np.ndarray, margin: float = 1.0) -> list[np.ndarray]:
    """Per box (M, 7), the ascending indices of the points (N, 3+) inside it (boundary included).

    Points are first pre-filtered (in their own dtype, padded, so never too tightly): per box
    on |x - x_box| when there are few boxes, else on a coarse bird's-eye grid marking the
    cells any box's circumscribed circle touches; survivors are tested exactly in float64.
    """
    points = np.asarray(points)
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, BOX_DIM)
    if len(boxes) == 0 or len(points) == 0:
        return [np.zeros(0, np.int64) for _ in range(len(boxes))]
    half = boxes[:, L:H + 1] * (0.5 * margin)
    radius = np.hypot(half[:, 0], half[:, 1]) * (1 + 1e-6) + 1e-3
    if len(boxes) <= _FEW_BOXES:
        xs = points[:, 0]
        return [_inside(points, np.nonzero(np.abs(xs - box[X]) <= radius[m])[0], boxes[m:m + 1], half[m:m + 1])[0]
                for m, box in enumerate(boxes)]
    return _inside(points, _near_boxes(points, boxes, radius), boxes, half)


def _inside(points: np.ndarray, candidates: np.ndarray, boxes: np.ndarray, half: np.ndarray) -> list[np.ndarray]:
    """The exact test of candidate points against boxes (M, 7) with half sizes (M, 3): per box,
    the candidates inside. Blocks of boxes x candidates stay under about a million entries."""
    p = points[candidates, :3].astype(np.float64)
    out = []
    block = max(1, (1 << 20) // max(len(candidates), 1))
    for b0 in range(0, len(boxes), block):
        bx, hb = boxes[b0:b0 + block], half[b0:b0 + block]
        c, s = np.cos(bx[:, YAW])[:, None], np.sin(bx[:, YAW])[:, None]
        dx, dy = p[None, :, 0] - bx[:, X, None], p[None, :, 1] - bx[:, Y, None]
        inside = (
            (np.abs(c * dx + s * dy) <= hb[:, 0, None])
            & (np.abs(-s * dx + c * dy) <= hb[:, 1, None])
            & (np.abs(p[None, :, 2] - bx[:, Z, None]) <= hb[:, 2, None])
        )
        out.extend(candidates[row] for row in inside)
    return out


def _near_boxes(points: np.ndarray, boxes: np.ndarray, radius: np.ndarray, max_cells: int = 1 << 20) -> np.ndarray:
    """Ascending indices of the points whose bird's-eye grid cell is touched by some box's
    circle of ``radius`` (a superset of the points in any box). A LiDAR sweep
    is mostly ground and walls far from every box, so this drops most points in a few
    vectorised passes instead of one full pass per box."""
    lo = (boxes[:, :2] - radius[:, None]).min(0) - 1.0
    hi = (boxes[:, :2] + radius[:, None]).max(0) + 1.0
    cell = max(float(np.median(radius)), 0.5)
    while np.prod(np.ceil((hi - lo) / cell)) > max_cells:
        cell *= 2
    # One unmarked cell of border on every side catches the points outside the grid.
    shape = np.ceil((hi - lo) / cell).astype(np.int64) + 3
    marked = np.zeros(shape, dtype=bool)
    first = np.floor((boxes[:, :2] - radius[:, None] - lo) / cell).astype(np.int64) + 1
    last = np.floor((boxes[:, :2] + radius[:, None] - lo) / cell).astype(np.int64) + 1
    for (i0, j0), (i1, j1) in zip(first, last):
        marked[i0:i1 + 1, j0:j1 + 1] = True
    # Cells in the points' dtype (the 1 m margin of the grid absorbs rounding); truncation
    # instead of floor only moves points left of the grid into its unmarked border.
    dtype = points.dtype.type if points.dtype in (np.float32, np.float64) else np.float64
    cells = []
    for axis in (0, 1):
        c = (points[:, axis] - dtype(lo[axis])) * dtype(1.0 / cell) + dtype(1.0)
        cells.append(np.fmin(np.fmax(c, 0), shape[axis] - 1).astype(np.int32))  # fmax: NaN -> 0
    idx = np.nonzero(marked.ravel()[cells[0] * shape[1] + cells[1]])[0]
    return idx


def point_box_labels(points: np.ndarray, boxes: np.ndarray, margin: float = 1.0) -> np.ndarray:
    """The box each point lies in, for colouring a whole sweep by box.

    The same membership as :func:`points_in_boxes_index` (boundary included, float64 test) in
    one compiled pass over the points, each tested only against the boxes registered in its
    bird's-eye grid cell.

    Args:
        points: (N, 3+) points; only x, y, z are read.
        boxes: (M, 7) boxes.
        margin: each box's size is scaled by it.

    Returns:
        (N,) int64: the index of the last box that contains the point, -1 for none.

    Example:
        >>> boxes = np.array([[0, 0, 0, 0, 2, 2, 2], [0.5, 0, 0, 0, 2, 2, 2]])
        >>> point_box_labels(np.array([[-0.8, 0, 0], [0.2, 0, 0], [5, 0, 0]]), boxes)
        array([ 0,  1, -1])
    """
    points = np.ascontiguousarray(points)
    if points.dtype not in (np.float32, np.float64):
        points = points.astype(np.float64)
    if points.ndim != 2 or points.shape[1] < 3:
        raise ValueError(f"points must be (N, 3+), got shape {points.shape}")
    boxes = np.ascontiguousarray(boxes, dtype=np.float64).reshape(-1, BOX_DIM)
    if len(boxes) == 0 or len(points) == 0:
        return np.full(len(points), -1, np.int64)
    return _point_box_labels(points, boxes, float(margin))


@njit(cache=True, nogil=True)
def _point_box_labels(points, boxes, margin):
    n, m = points.shape[0], boxes.shape[0]
    half = boxes[:, L:H + 1] * (0.5 * margin)
    cos, sin = np.cos(boxes[:, YAW]), np.sin(boxes[:, YAW])
    radius = np.sqrt(half[:, 0] ** 2 + half[:, 1] ** 2) * (1 + 1e-6) + 1e-3
    lo_x, lo_y = np.min(boxes[:, X] - radius) - 1.0, np.min(boxes[:, Y] - radius) - 1.0
    hi_x, hi_y = np.max(boxes[:, X] + radius) + 1.0, np.max(boxes[:, Y] + radius) + 1.0
    cell = max(2.0 * np.median(radius), 0.5)
    while ((hi_x - lo_x) / cell + 1) * ((hi_y - lo_y) / cell + 1) > 1 << 20:  # far-apart boxes
        cell *= 2.0
    nx, ny = int((hi_x - lo_x) / cell) + 1, int((hi_y - lo_y) / cell) + 1
    # Cells -> boxes as compressed rows: count, offsets, fill (boxes ascending in each cell).
    first = np.empty((m, 2), np.int64)
    last = np.empty((m, 2), np.int64)
    count = np.zeros(nx * ny + 1, np.int64)
    for b in range(m):
        first[b, 0] = int((boxes[b, X] - radius[b] - lo_x) / cell)
        first[b, 1] = int((boxes[b, Y] - radius[b] - lo_y) / cell)
        last[b, 0] = int((boxes[b, X] + radius[b] - lo_x) / cell)
        last[b, 1] = int((boxes[b, Y] + radius[b] - lo_y) / cell)
        for i in range(first[b, 0], last[b, 0] + 1):
            for j in range(first[b, 1], last[b, 1] + 1):
                count[i * ny + j + 1] += 1
    offsets = np.cumsum(count)
    members = np.empty(offsets[-1], np.int64)
    fill = offsets[:-1].copy()
    for b in range(m):
        for i in range(first[b, 0], last[b, 0] + 1):
            for j in range(first[b, 1], last[b, 1] + 1):
                members[fill[i * ny + j]] = b
                fill[i * ny + j] += 1
    out = np.full(n, -1, np.int64)
    inv = 1.0 / cell
    for p in range(n):
        px, py = float(points[p, 0]), float(points[p, 1])
        fx, fy = (px - lo_x) * inv, (py - lo_y) * inv
        if not (fx >= 0.0 and fy >= 0.0 and fx < nx and fy < ny):  # also rejects NaN
            continue
        c = int(fx) * ny + int(fy)
        pz = float(points[p, 2])
        for k in range(offsets[c], offsets[c + 1]):
            b = members[k]
            dx, dy = px - boxes[b, X], py - boxes[b, Y]
            if (abs(cos[b] * dx + sin[b] * dy) <= half[b, 0] and abs(-sin[b] * dx + cos[b] * dy) <= half[b, 1]
                    and abs(pz - boxes[b, Z]) <= half[b, 2]):
                out[p] = b  # ascending within the cell: the last box wins
    return out


@dataclass(frozen=True)
class Crop:
    """Points of one box, aligned to the box frame and resampled to a fixed count.

    points: (n_points, C) float32, box-frame xyz (+ extra channels); all zeros when empty.
    n_raw: how many raw points lay inside the enlarged box.
    """

    points: np.ndarray
    n_raw: int

    @property
    def empty(self) -> bool:
        return self.n_raw == 0


def crop_and_align(
    points: np.ndarray,
    box: np.ndarray,
    n_points: int = 150,
    margin: float = 1.1,
    rng: np.random.Generator | None = None,
) -> Crop:
    """The points of one box in the box's own frame, resampled to a fixed count: an embedding's input.

    Args:
        points: (N, 3+) points (x, y, z, extra channels).
        box: (7,) the box; its size is scaled by ``margin`` for the crop.
        n_points: the crop's point count: drawn without replacement when the box holds enough,
            otherwise all points tiled plus a random remainder.
        margin: the box's size scale.
        rng: the resampling's generator (a fixed seed when None).

    Returns:
        A :class:`Crop` with ``points`` (n_points, C) float32; an empty box gives ``n_raw == 0``
        (check :attr:`Crop.empty`).

    Example:
        >>> points = np.array([[10.5, 0, 0], [9.5, 0.2, 0], [30, 0, 0]])
        >>> crop = crop_and_align(points, np.array([10, 0, 0, np.pi / 2, 4, 2, 2]), n_points=4)
        >>> crop.n_raw, crop.points.shape, bool(np.abs(crop.points[:, 0]).max() < 0.3)
        (2, (4, 3), True)
    """
    rng = rng if rng is not None else np.random.default_rng(0)
    points = np.asarray(points)
    box = np.asarray(box, dtype=np.float64)
    inside = points_in_boxes(points, box[None], margin=margin)[0]
    raw = points[inside]
    n_raw = len(raw)
    if n_raw == 0:
        return Crop(np.zeros((n_points, points.shape[1]), dtype=np.float32), 0)
    if n_raw >= n_points:
        pick = rng.choice(n_raw, size=n_points, replace=False)
    else:
        reps = n_points // n_raw
        pick = np.concatenate([np.tile(np.arange(n_raw), reps), rng.choice(n_raw, n_points - reps * n_raw, replace=False)])
    aligned = to_box_frame(raw[pick], box)
    return Crop(aligned.astype(np.float32), n_raw)


def iou3d_matrix(boxes_a: np.ndarray, boxes_b: np.ndarray) -> np.ndarray:
    """Exact 3D IoU of rotated boxes: bird's-eye rectangle intersection times height overlap.

    Pairs whose bounding circles do not touch, or whose heights do not overlap, are 0 without
    clipping. Compiled (the same areas as shapely's polygon intersection to rounding:
    tests/ssda_core/data/test_geometry.py), without the GIL.

    Args:
        boxes_a: (N, 7) boxes.
        boxes_b: (M, 7) boxes.

    Returns:
        (N, M) IoU in [0, 1].

    Example:
        >>> a = np.array([[0, 0, 0, 0, 4, 2, 2]])
        >>> iou3d_matrix(a, np.array([[0, 0, 0, np.pi, 4, 2, 2], [2, 0, 0, 0, 4, 2, 2]])).round(3)
        array([[1.   , 0.333]])
    """
    a = np.ascontiguousarray(boxes_a, dtype=np.float64).reshape(-1, BOX_DIM)
    b = np.ascontiguousarray(boxes_b, dtype=np.float64).reshape(-1, BOX_DIM)
    if len(a) == 0 or len(b) == 0:
        return np.zeros((len(a), len(b)))
    return _iou3d_matrix(a, b, np.ascontiguousarray(bev_corners(a)), np.ascontiguousarray(bev_corners(b)))


@njit(cache=True, nogil=True)
def _iou3d_matrix(a, b, corners_a, corners_b):
    n, m = a.shape[0], b.shape[0]
    out = np.zeros((n, m))
    buffer = np.empty((2, 16, 2))  # clipped polygons: a convex quad cut by four half-planes
    # Bounding-circle radius and volume of each box, once (not once per pair).
    radius_b, vol_b = np.empty(m), np.empty(m)
    for j in range(m):
        radius_b[j] = 0.5 * np.hypot(b[j, L], b[j, W])
        vol_b[j] = b[j, L] * b[j, W] * b[j, H]
    for i in range(n):
        ra = 0.5 * np.hypot(a[i, L], a[i, W])
        vol_a = a[i, L] * a[i, W] * a[i, H]
        for j in range(m):
            z_overlap = min(a[i, Z] + a[i, H] / 2, b[j, Z] + b[j, H] / 2) - max(a[i, Z] - a[i, H] / 2, b[j, Z] - b[j, H] / 2)
            if z_overlap <= 0:
                continue
            if np.hypot(a[i, X] - b[j, X], a[i, Y] - b[j, Y]) > ra + radius_b[j]:
                continue
            inter = _convex_intersection_area(corners_a[i], corners_b[j], buffer) * z_overlap
            out[i, j] = inter / (vol_a + vol_b[j] - inter)
    return out


@njit(cache=True, nogil=True)
def _convex_intersection_area(subject, clip, buffer):
    """Area of the intersection of two convex polygons given counter-clockwise, (4, 2) each
    (Sutherland-Hodgman: the subject clipped by each edge of ``clip``; shoelace area)."""
    cur, nxt = buffer[0], buffer[1]
    count = subject.shape[0]
    for k in range(count):
        cur[k, 0], cur[k, 1] = subject[k, 0], subject[k, 1]
    n_clip = clip.shape[0]
    for e in range(n_clip):
        if count == 0:
            return 0.0
        ex0, ey0 = clip[e, 0], clip[e, 1]
        ex1, ey1 = clip[(e + 1) % n_clip, 0], clip[(e + 1) % n_clip, 1]
        dx, dy = ex1 - ex0, ey1 - ey0
        out = 0
        for k in range(count):
            px, py = cur[k, 0], cur[k, 1]
            qx, qy = cur[(k + 1) % count, 0], cur[(k + 1) % count, 1]
            sp = dx * (py - ey0) - dy * (px - ex0)  # >= 0: left of the edge, inside
            sq = dx * (qy - ey0) - dy * (qx - ex0)
            if sp >= 0:
                nxt[out, 0], nxt[out, 1] = px, py
                out += 1
            if (sp >= 0) != (sq >= 0):
                t = sp / (sp - sq)
                nxt[out, 0], nxt[out, 1] = px + t * (qx - px), py + t * (qy - py)
                out += 1
        cur, nxt = nxt, cur
        count = out
    area = 0.0
    for k in range(count):
        area += cur[k, 0] * cur[(k + 1) % count, 1] - cur[(k + 1) % count, 0] * cur[k, 1]
    return max(0.5 * area, 0.0)
