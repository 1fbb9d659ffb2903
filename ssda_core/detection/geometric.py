"""A LiDAR detector that needs no labels (issue 33): ground removed, the rest clustered, an
oriented box fitted to each cluster, a class from size priors and a score from the fit.

The stages, each a choice measured in ``studies/geometric_detector.py`` (docs/detection.md):

- **ground**: ``"grid"`` (the lowest point of each 2 m bird's-eye cell; a cell whose lowest
  point stands more than ``ground_step`` above its 3 x 3 neighbourhood's, as where a car's body
  covers it, takes the neighbourhood's) or ``"plane"``
  (open3d's RANSAC plane through the points below the sensor);
- **clustering**: ``"grid"`` (connected components of a bird's-eye occupancy grid,
  ``scipy.ndimage.label``) or ``"dbscan"`` (open3d's DBSCAN on the points' x, y);
- **box**: the rectangle of the angle that best fits the cluster in bird's-eye view,
  ``"closeness"`` (the L-shape criterion of Zhang et al., IV 2017: points close to two
  perpendicular edges) or ``"area"`` (the minimum-area rectangle); then, for a car-like cluster
  seen from one side, grown to the class's prior size away from the sensor (the hidden side);
  the bottom at the local ground, the top at the highest point; a rectangle covering the
  sensor is the vehicle it rides on, not an object;
- **overhang**: a cluster no class fits is fitted again on its points below
  ``overhang_height``, part by connected part (a car under a tree's crown).

Points are in the sensor's frame, x forward, y left, z up (KITTI's and AV2's LiDAR frame);
boxes come out as :class:`~ssda_core.data.boxes.Boxes` rows ``(x, y, z, yaw, l, w, h)``, z the
box's centre.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ssda_core.data.boxes import Boxes
from ssda_core.errors import ConfigError

__all__ = ["CLASS_PRIORS", "Detection", "GeometricConfig", "detect_points"]

# Mean sizes (l, w, h) in metres each class's boxes grow to and are scored against: KITTI's
# train means for Pedestrian and Cyclist, a passenger car between KITTI's (3.9 x 1.6 x 1.5) and
# Argoverse 2's regular vehicles (about 4.6 x 1.9 x 1.7). Priors, not fitted to any evaluation set.
CLASS_PRIORS = {
    "Car": (4.3, 1.8, 1.6),
    "Pedestrian": (0.8, 0.6, 1.75),
    "Cyclist": (1.75, 0.6, 1.75),
}


# The diagonal of the largest car-like box (6.5 x 2.6 m): a bridged cluster beyond it is split.
MAX_CAR_DIAGONAL = 7.0


@dataclass(frozen=True)
class GeometricConfig:
    """The detector's settings (metres unless named otherwise)."""

    max_range: float = 70.0  # bird's-eye radius kept around the sensor
    ground: str = "grid"  # "grid" or "plane"
    ground_cell: float = 2.0  # the ground grid's cell
    ground_margin: float = 0.25  # points this close above the ground are ground
    ground_step: float = 0.3  # a cell's lowest point this far above its neighbours' is no ground
    max_height: float = 4.0  # points higher above the ground are dropped (canopies, walls' tops)
    # A cluster of no class is tried again on its points below this height above the ground,
    # in its connected parts (a car under a canopy); 0 turns it off.
    overhang_height: float = 3.0
    clustering: str = "grid"  # "grid" or "dbscan"
    cluster_cell: float = 0.3  # the occupancy grid's cell; DBSCAN's eps is 1.5 of it
    cluster_bridge: int = 1  # empty cells a gap may have inside one cluster (far objects' rings)
    min_points: int = 10  # fewer points in a cluster: not an object
    box: str = "closeness"  # "closeness" or "area"
    angle_steps: int = 45  # angles tried in [0, 90) degrees
    grow: bool = True  # grow car-like boxes to the prior size away from the sensor
    fit_points: int = 400  # points of a cluster the rectangle search uses at most
    # Boxes kept only with their centre within this angle ahead (x forward): 360 keeps all
    # around; 90 is a front camera's field, where KITTI and the simulator label (all points are
    # still used for the ground and the clusters).
    fov_deg: float = 360.0

    def __post_init__(self) -> None:
        for name, allowed in (("ground", ("grid", "plane")), ("clustering", ("grid", "dbscan")),
                              ("box", ("closeness", "area"))):
            if getattr(self, name) not in allowed:
                raise ConfigError(f"{name} must be one of {', '.join(allowed)}, got {getattr(self, name)!r}", field=name)
        if not np.isfinite(self.overhang_height) or self.overhang_height < 0:
            raise ConfigError(f"overhang_height must be a number >= 0, got {self.overhang_height!r}", field="overhang_height")
        for name in ("max_range", "ground_cell", "cluster_cell", "max_height"):
            if not np.isfinite(getattr(self, name)) or getattr(self, name) <= 0:
                raise ConfigError(f"{name} must be a positive number, got {getattr(self, name)!r}", field=name)
        if self.cluster_bridge < 0:
            raise ConfigError(f"cluster_bridge must not be negative, got {self.cluster_bridge}", field="cluster_bridge")
        if not 0 < self.fov_deg <= 360:
            raise ConfigError(f"fov_deg must be in (0, 360], got {self.fov_deg!r}", field="fov_deg")
        if self.min_points < 1 or self.angle_steps < 1 or self.fit_points < 3:
            raise ConfigError("min_points and angle_steps must be at least 1, fit_points at least 3", field="min_points")


@dataclass(frozen=True)
class Detection:
    """One sweep's detections.

    boxes: the kept boxes (classes Car, Pedestrian, Cyclist; scores in (0, 1); num_points).
    dropped: clusters of no class (walls, poles, vegetation, trucks): their count.
    seconds: wall time of each stage ("ground", "cluster", "fit").
    """

    boxes: Boxes
    dropped: int
    seconds: dict = field(default_factory=dict)


def detect_points(points: np.ndarray, config: GeometricConfig = GeometricConfig(), rng_seed: int = 0) -> Detection:
    """Detect objects in one sweep without labels.

    Args:
        points: (N, 3+) float LiDAR points, sensor frame (x forward, y left, z up); finite.
        config: the stages' choices and settings.
        rng_seed: seeds the subsample of a large cluster's points for its fit (and RANSAC).

    Returns:
        A :class:`Detection`.

    Raises:
        ValueError: points not (N, 3+) or not all finite (a reader names the file first).

    Example:
        >>> rng = np.random.default_rng(0)
        >>> road = np.c_[rng.uniform(-20, 20, (4000, 2)), np.full(4000, -1.73)]
        >>> side = np.c_[rng.uniform(8, 12.2, 300), np.full(300, 3.0), rng.uniform(-1.4, -0.2, 300)]
        >>> back = np.c_[np.full(150, 8.0), rng.uniform(3.0, 4.8, 150), rng.uniform(-1.4, -0.2, 150)]
        >>> found = detect_points(np.r_[road, side, back])
        >>> found.boxes.class_names.tolist(), found.dropped
        (['Car'], 0)
        >>> found.boxes.params[0, [4, 5]].round(1).tolist()
        [4.3, 1.8]
    """
    pts = np.asarray(points)
    if pts.ndim != 2 or pts.shape[1] < 3:
        raise ValueError(f"points must be (N, 3+), got shape {pts.shape}")
    xyz = pts[:, :3].astype(np.float64)
    if not np.isfinite(xyz).all():
        raise ValueError("points must be finite (NaN or inf found)")
    seconds = {}
    t0 = time.perf_counter()
    keep = (xyz[:, 0] ** 2 + xyz[:, 1] ** 2) <= config.max_range ** 2
    xyz = xyz[keep]
    height, ground_at = _ground(xyz, config, rng_seed)
    above = (height > config.ground_margin) & (height < config.max_height)
    obj, obj_height = xyz[above], height[above]
    obj_ground = ground_at[above]
    t1 = time.perf_counter()
    seconds["ground"] = t1 - t0
    labels = _clusters(obj, config)
    t2 = time.perf_counter()
    seconds["cluster"] = t2 - t1
    boxes, dropped = _boxes(obj, obj_height, obj_ground, labels, config, np.random.default_rng(rng_seed))
    if config.fov_deg < 360 and len(boxes):
        boxes = boxes.select(np.abs(np.degrees(np.arctan2(boxes.params[:, 1], boxes.params[:, 0]))) <= config.fov_deg / 2)
    seconds["fit"] = time.perf_counter() - t2
    return Detection(boxes, dropped, seconds)


def _ground(xyz: np.ndarray, config: GeometricConfig, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Each point's height above the ground and the ground's z under it."""
    if len(xyz) == 0:
        return np.zeros(0), np.zeros(0)
    if config.ground == "plane":
        return _plane_ground(xyz, seed)
    from scipy.ndimage import minimum_filter

    cell = config.ground_cell
    n = int(np.ceil(2 * config.max_range / cell)) + 1
    ix = np.clip(((xyz[:, 0] + config.max_range) / cell).astype(np.int64), 0, n - 1)
    iy = np.clip(((xyz[:, 1] + config.max_range) / cell).astype(np.int64), 0, n - 1)
    flat = ix * n + iy
    lowest = np.full(n * n, np.inf)
    _min_by_cell(lowest, flat, xyz[:, 2])
    # A cell whose lowest point stands well above its neighbours' (a car's body covers it)
    # takes their ground; any other keeps its own, so that a slope or a kerb stays ground.
    around = minimum_filter(lowest.reshape(n, n), size=3, mode="nearest").reshape(-1)
    ground = np.where(lowest <= around + config.ground_step, lowest, around)
    ground_at = ground[flat]
    return xyz[:, 2] - ground_at, ground_at


def _min_by_cell(out: np.ndarray, cells: np.ndarray, values: np.ndarray) -> None:
    """out[c] = min(values of cell c), by one sort (np.minimum.at is slow on 100k+ points)."""
    order = np.lexsort((values, cells))
    sorted_cells = cells[order]
    first = np.r_[True, sorted_cells[1:] != sorted_cells[:-1]]
    out[sorted_cells[first]] = values[order][first]


def _plane_ground(xyz: np.ndarray, seed: int) -> tuple[np.ndarray, np.ndarray]:
    import open3d as o3d

    low = xyz[xyz[:, 2] < np.percentile(xyz[:, 2], 60)]
    o3d.utility.random.seed(int(seed))
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(low))
    (a, b, c, d), _ = cloud.segment_plane(distance_threshold=0.15, ransac_n=3, num_iterations=200)
    if c < 0:
        a, b, c, d = -a, -b, -c, -d
    c = max(c, 1e-6)
    ground_at = -(a * xyz[:, 0] + b * xyz[:, 1] + d) / c
    return xyz[:, 2] - ground_at, ground_at


_EIGHT = np.ones((3, 3), dtype=bool)  # cells touching at an edge or a corner are connected


def _cell_labels(grid: np.ndarray, ix: np.ndarray, iy: np.ndarray) -> np.ndarray:
    """The connected component (8-neighbour, numbered from 0) of the occupied cells ``grid``
    that each point's cell ``(ix, iy)`` lies in."""
    from scipy.ndimage import label

    components, _ = label(grid, structure=_EIGHT)
    return components[ix, iy].astype(np.int64) - 1


def _clusters(obj: np.ndarray, config: GeometricConfig) -> np.ndarray:
    """A cluster id for each point (-1: noise)."""
    if len(obj) == 0:
        return np.zeros(0, np.int64)
    if config.clustering == "dbscan":
        import open3d as o3d

        flat = np.c_[obj[:, :2], np.zeros(len(obj))]
        cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(flat))
        eps = (1.5 + 2 * config.cluster_bridge) * config.cluster_cell
        return np.asarray(cloud.cluster_dbscan(eps=eps, min_points=3), dtype=np.int64)
    cell = config.cluster_cell
    n = int(np.ceil(2 * config.max_range / cell)) + 1
    ix = np.clip(((obj[:, 0] + config.max_range) / cell).astype(np.int64), 0, n - 1)
    iy = np.clip(((obj[:, 1] + config.max_range) / cell).astype(np.int64), 0, n - 1)
    grid = np.zeros((n, n), dtype=bool)
    grid[ix, iy] = True
    labels = _cell_labels(grid, ix, iy)
    if not config.cluster_bridge:
        return labels
    from scipy.ndimage import binary_dilation

    # Labelled on a dilated grid, points keeping their own cells: gaps of up to 2 x
    # cluster_bridge cells join (a far car's LiDAR rings lie a metre apart on its roof). A
    # joined cluster larger than any car keeps its undilated parts (parked cars in a row).
    joined = _cell_labels(binary_dilation(grid, structure=_EIGHT, iterations=config.cluster_bridge), ix, iy)
    lo = np.full((joined.max() + 1, 2), np.inf)
    hi = np.full((joined.max() + 1, 2), -np.inf)
    np.minimum.at(lo, joined, obj[:, :2])
    np.maximum.at(hi, joined, obj[:, :2])
    too_big = np.hypot(*(hi - lo).T) > MAX_CAR_DIAGONAL
    return np.where(too_big[joined], joined.max() + 1 + labels, joined)


def _boxes(obj, height, ground_at, labels, config: GeometricConfig, rng) -> tuple[Boxes, int]:
    rows, names, scores, counts = [], [], [], []
    dropped = 0
    angles = np.linspace(0.0, np.pi / 2, config.angle_steps, endpoint=False)
    for idx in _groups(labels, config.min_points):
        whole = _fit(obj, ground_at, idx, config, angles, rng)
        fitted = [whole] if whole is not None else []
        low = idx[height[idx] < config.overhang_height]
        if not fitted and len(low) >= config.min_points:
            # Tried again below the overhang, in its connected parts: a car under a tree's
            # canopy or beside a sign joins them in bird's-eye view, and the join has no class.
            # A part cut at the overhang (a trunk, a wall) stands taller than any class.
            fitted = [fit for part in _groups(_components(obj[low, :2], config.cluster_cell), config.min_points)
                      if (fit := _fit(obj, ground_at, low[part], config, angles, rng)) is not None]
        if not fitted:
            dropped += 1
            continue
        for row, name, score, count in fitted:
            rows.append(row)
            names.append(name)
            scores.append(score)
            counts.append(count)
    if not rows:
        return Boxes.empty(), dropped
    return Boxes(np.array(rows), np.array(names), scores=np.array(scores), num_points=np.array(counts)), dropped


def _groups(labels: np.ndarray, min_points: int) -> list[np.ndarray]:
    """The indices of each label's points (label >= 0, at least ``min_points`` of them)."""
    if not len(labels):
        return []
    order = np.argsort(labels, kind="stable")
    sorted_labels = labels[order]
    starts = np.flatnonzero(np.r_[True, sorted_labels[1:] != sorted_labels[:-1]])
    ends = np.r_[starts[1:], len(order)]
    return [order[s:e] for s, e in zip(starts, ends) if sorted_labels[s] >= 0 and e - s >= min_points]


def _components(xy: np.ndarray, cell: float) -> np.ndarray:
    """Connected components (8-neighbour) of the points' cells on a ``cell`` grid: a label each."""
    ij = ((xy - xy.min(0)) / cell).astype(np.int64)
    grid = np.zeros(ij.max(0) + 1, dtype=bool)
    grid[ij[:, 0], ij[:, 1]] = True
    return _cell_labels(grid, ij[:, 0], ij[:, 1])


def _fit(obj, ground_at, idx, config: GeometricConfig, angles, rng):
    """One cluster's box: ((x, y, z, yaw, l, w, h), class, score, points), or None (no class)."""
    xy = obj[idx, :2]
    span = xy.max(0) - xy.min(0)
    if np.hypot(*span) > 12.0:  # walls, buildings, rows of parked cars: no single object
        return None
    fit = xy if len(xy) <= config.fit_points else xy[rng.choice(len(xy), config.fit_points, replace=False)]
    yaw, centre, (length, width) = _rectangle(fit, xy, angles, config.box)
    if _holds_sensor(centre, yaw, length, width):  # the ego vehicle's own roof and body
        return None
    bottom = float(np.median(ground_at[idx]))
    h = float(obj[idx, 2].max()) - bottom
    name = _size_class(length, width, h)
    if name == "Cyclist" and _facing_sensor(centre, yaw) and length >= FACE_MIN:
        # A 1.3-2.2 m line across the line of sight is far more often a car's back or
        # front than a cyclist crossing: the car's width, its length hidden behind.
        name, yaw, length, width = "Car", yaw + np.pi / 2, width, length
    if name is None:
        return None
    if config.grow:
        centre, length, width = _grow(centre, yaw, length, width, CLASS_PRIORS[name])
    row = (centre[0], centre[1], bottom + h / 2, yaw, length, width, h)
    return row, name, _score(len(idx), length, width, h, CLASS_PRIORS[name]), len(idx)


def _holds_sensor(centre, yaw: float, length: float, width: float) -> bool:
    """Whether the bird's-eye rectangle covers the sensor (the origin): then it is the vehicle
    the sensor rides on (nuScenes' sweeps keep its roof's returns), not an object."""
    u = np.array([np.cos(yaw), np.sin(yaw)])
    offset = -np.asarray(centre, dtype=np.float64)
    return bool(abs(offset @ u) <= length / 2 and abs(offset @ np.array([-u[1], u[0]])) <= width / 2)


def _rectangle(fit: np.ndarray, xy: np.ndarray, angles: np.ndarray, criterion: str):
    """The bird's-eye rectangle of the best angle: (yaw, centre (2,), (length, width)), length
    along yaw and at least the width; its extent from all the cluster's points."""
    directions = np.stack([np.cos(angles), np.sin(angles)])  # (2, A)
    c1 = fit @ directions  # (n, A): along each angle
    c2 = fit @ np.stack([-directions[1], directions[0]])  # across it
    lo1, hi1, lo2, hi2 = c1.min(0), c1.max(0), c2.min(0), c2.max(0)
    if criterion == "area":
        best = int(np.argmin((hi1 - lo1) * (hi2 - lo2)))
    else:
        d1 = np.minimum(hi1 - c1, c1 - lo1)
        d2 = np.minimum(hi2 - c2, c2 - lo2)
        best = int(np.argmax((1.0 / np.maximum(np.minimum(d1, d2), 0.01)).sum(0)))
    a = angles[best]
    u = np.array([np.cos(a), np.sin(a)])
    v = np.array([-u[1], u[0]])
    p1, p2 = xy @ u, xy @ v
    ext1, ext2 = p1.max() - p1.min(), p2.max() - p2.min()
    centre = u * (p1.max() + p1.min()) / 2 + v * (p2.max() + p2.min()) / 2
    if ext2 > ext1:
        return float(np.arctan2(v[1], v[0])), centre, (float(ext2), float(ext1))
    return float(a), centre, (float(ext1), float(ext2))


def _size_class(length: float, width: float, height: float) -> str | None:
    """The class the visible size fits (length >= width), or None (other)."""
    if not 0.9 <= height <= 2.4:
        return None
    if length <= 1.1 and width <= 1.0 and height <= 2.1:
        return "Pedestrian"
    if length <= 2.2 and width <= 1.0 and height <= 2.1:
        return "Cyclist"
    if length <= 6.5 and width <= 2.6 and (length > 2.2 or width > 1.0):
        return "Car"
    return None


FACE_MIN = 1.3  # metres: a car's back is at least this wide


def _facing_sensor(centre, yaw: float, within_deg: float = 30.0) -> bool:
    """Whether a box's long axis lies within ``within_deg`` of square to the line of sight."""
    sight = np.arctan2(centre[1], centre[0])
    off = abs((yaw - sight + np.pi / 2) % np.pi - np.pi / 2)  # 0: along the line of sight
    return bool(off >= np.radians(90.0 - within_deg))


def _grow(centre, yaw, length, width, prior):
    """Grow a box seen from one side to the prior's length and width, keeping the edges that
    face the sensor (at the origin) and moving the hidden ones."""
    u = np.array([np.cos(yaw), np.sin(yaw)])
    v = np.array([-u[1], u[0]])
    centre = np.asarray(centre, dtype=np.float64)
    for axis, extent, target in ((u, length, prior[0]), (v, width, prior[1])):
        if extent >= target:
            continue
        # Move the centre away from the sensor along this axis by half the growth.
        side = -np.sign(float(centre @ axis)) or 1.0
        centre = centre - side * axis * (target - extent) / 2
    return centre, max(length, prior[0]), max(width, prior[1])


def _score(n_points: int, length: float, width: float, height: float, prior) -> float:
    """In (0, 1): more points and a size nearer the prior score higher."""
    points = 1.0 - np.exp(-n_points / 40.0)
    misfit = sum(abs(x - p) / p for x, p in zip((length, width, height), prior))
    return float(points * np.exp(-misfit))
