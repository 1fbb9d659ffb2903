"""Built-in synthetic LiDAR world with a simulated detector.

A road (its centre line a sequence of straight and curved pieces) with a ground plane,
buildings, walls, poles and parked vehicles beside it; an ego vehicle that drives along it
(cruising, turning with the road, stopping); moving actors: cars (most), vans and trucks,
pedestrians and cyclists. Every actor has its own procedural mesh (body, hood / cabin / trunk
profile, roof, wheels, extras such as roof boxes); some cars are near-twins of another
(hard negatives), often driving beside it. Actors keep their lanes, change lanes, brake and
stop, cross the road, enter and leave the view and are hidden by others.

A spinning LiDAR (default like an HDL-64E: 64 beams from +2 to -24.9 degrees, 2048 azimuth
steps, 10 Hz) is cast with open3d's ``RaycastingScene``, with range noise and dropout and an
intensity channel (albedo times incidence). Points are in the sensor frame (x forward, y left,
z up; the ground lies 1.73 m below).

Ground truth: boxes with track ids for actors within ``label_range`` in the front
``fov_deg``, with the number of points inside and a KITTI occlusion level from the visible
fraction of the actor (rays hitting it with and without occluders). The simulated detector
(:mod:`ssda_core.sim.detector_model`, statistics measured from PointRCNN on KITTI) turns them
into detections.

Everything is a function of (seed, sequence, frame): frames can be made in any order, and the
same seed gives the same bytes.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, replace
from functools import cached_property

import numpy as np

from ssda_core.check import check_range, check_seed
from ssda_core.data.boxes import CLASSES, Boxes
from ssda_core.data.geometry import (
    L,
    W,
    _near_boxes,
    points_in_boxes,
    points_in_boxes_index,
    wrap_angle,
)
from ssda_core.data.kitti import MAX_FRAMES, Calibration, project_to_image
from ssda_core.engine import SequenceSource
from ssda_core.errors import ConfigError, DataFormatError
from ssda_core.io import check_free_space, output_folder, read_json
from ssda_core.sim.detector_model import DetectorModel

MAX_SEQUENCES = 9_999  # KITTI names a sequence by four digits
MAX_ACTORS = 10_000

SIM_CLASSES = CLASSES
IMAGE_SIZE = (1242, 375)
# A world written with points="near-boxes" keeps of each written frame only the points within
# a vertical cylinder around each label and detection box: radius NEAR_BOX_SCALE times the box's
# half diagonal plus NEAR_BOX_PAD metres, every height. A cylinder holds a box of any heading
# whose own circle fits in it (:func:`boxes_covered`), so every crop the method takes of a
# stored box is whole by construction: detections and truth at margin 1.1 (1.1 half
# diagonals), truth with SOT's box noise (centre moved by 0.1 of the size, 1.21 half
# diagonals more). The pseudo-labels' smoothed track boxes are checked and, in the rare frame
# where one reaches beyond, cropped from the frame simulated again (:func:`whole_points`).
NEAR_BOX_SCALE = 1.5
NEAR_BOX_PAD = 1.0
POINT_CONTENTS = ("all", "near-boxes")


@dataclass(frozen=True)
class LidarConfig:
    beams: int = 64
    elevation_top_deg: float = 2.0
    elevation_bottom_deg: float = -24.9
    azimuth_steps: int = 2048
    max_range: float = 120.0
    range_noise_std: float = 0.02
    dropout: float = 0.05
    sensor_height: float = 1.73

    def __post_init__(self) -> None:
        if self.beams < 1 or self.azimuth_steps < 8:
            raise ConfigError(f"lidar needs at least 1 beam and 8 azimuth steps, got {self.beams}, {self.azimuth_steps}")
        if not 0 <= self.dropout < 1 or self.range_noise_std < 0 or self.max_range <= 0:
            raise ConfigError("lidar dropout must be in [0, 1), range noise >= 0, max range > 0")


@dataclass(frozen=True)
class SimConfig:
    """What to simulate. ``actors`` counts moving and parked actors of a sequence."""

    frames: int = 100
    actors: int = 20
    classes: tuple[str, ...] = SIM_CLASSES
    vans_and_trucks: bool = True
    lidar: LidarConfig = field(default_factory=LidarConfig)
    label_range: float = 70.0
    fov_deg: float = 90.0
    frame_period: float = 0.1
    twin_fraction: float = 0.3
    # Pedestrians walk in groups of 1 + Poisson(this) (each group's members are drawn from the
    # actors' pedestrians): fitted by scripts/fit_detector_model.py so that the share of
    # pedestrians with another within 2 m matches KITTI train's (0 = everyone alone).
    pedestrian_group_mean: float = 0.65

    def __post_init__(self) -> None:
        check_range("frames", self.frames, 1, MAX_FRAMES)
        if self.pedestrian_group_mean < 0:
            raise ConfigError(f"pedestrian_group_mean must not be negative, got {self.pedestrian_group_mean}")
        check_range("actors", self.actors, 0, MAX_ACTORS)
        unknown = [c for c in self.classes if c not in SIM_CLASSES]
        if unknown or not self.classes:
            raise ConfigError(f"unknown class {unknown[0] if unknown else ''!r}; the simulator knows {', '.join(SIM_CLASSES)}")


# ---------------------------------------------------------------- meshes (numpy, local frame)

_BOX_FACES = np.array(
    [[0, 2, 1], [0, 3, 2], [4, 5, 6], [4, 6, 7], [0, 1, 5], [0, 5, 4],
     [1, 2, 6], [1, 6, 5], [2, 3, 7], [2, 7, 6], [3, 0, 4], [3, 4, 7]], dtype=np.int64,
)


def _box(cx, cy, z0, l, w, h):
    x = np.array([1, -1, -1, 1, 1, -1, -1, 1]) * l / 2 + cx
    y = np.array([1, 1, -1, -1, 1, 1, -1, -1]) * w / 2 + cy
    z = np.array([0, 0, 0, 0, 1, 1, 1, 1]) * h + z0
    return np.stack([x, y, z], 1), _BOX_FACES


def _cylinder_y(cx, cy, cz, r, width, n=10):
    """A wheel: cylinder along y."""
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    ring = np.stack([cx + r * np.cos(a), np.zeros(n), cz + r * np.sin(a)], 1)
    left, right = ring.copy(), ring.copy()
    left[:, 1] = cy + width / 2
    right[:, 1] = cy - width / 2
    v = np.concatenate([left, right])
    faces = []
    for i in range(n):
        j = (i + 1) % n
        faces += [[i, j, n + j], [i, n + j, n + i]]
    for i in range(1, n - 1):
        faces += [[0, i, i + 1], [n, n + i + 1, n + i]]
    return v, np.array(faces, np.int64)


def _merge(parts):
    verts, faces, off = [], [], 0
    for v, f in parts:
        verts.append(v)
        faces.append(f + off)
        off += len(v)
    return np.concatenate(verts), np.concatenate(faces)


@dataclass(frozen=True)
class ActorShape:
    """A procedural actor mesh in its local frame (x forward, y left, z up from the ground),
    centred in x and y. ``size`` = (l, w, h) of its tight box."""

    class_name: str
    label: str  # the label class: Car, Van, Truck, Pedestrian, Cyclist
    vertices: np.ndarray
    faces: np.ndarray
    params: tuple[float, ...]

    @cached_property
    def size(self) -> np.ndarray:
        lo, hi = self.vertices.min(0), self.vertices.max(0)
        return hi - lo

    @cached_property
    def centre(self) -> np.ndarray:
        lo, hi = self.vertices.min(0), self.vertices.max(0)
        return (lo + hi) / 2


def car_shape(p: dict) -> tuple[np.ndarray, np.ndarray]:
    L, W, H = p["L"], p["W"], p["H"]
    clear, r = p["clearance"], p["wheel_r"]
    body_h = p["body_frac"] * H - clear
    parts = [_box(0, 0, clear, L, W, body_h)]
    cab_l = p["cabin_frac"] * L
    cab_x = p["cabin_shift"] * L
    cab_h = H - clear - body_h
    roof = p["roof_taper"]
    # Cabin in two tiers: the lower full, the upper narrower and shorter (roof profile).
    parts.append(_box(cab_x, 0, clear + body_h, cab_l, 0.92 * W, cab_h * (1 - roof)))
    parts.append(_box(cab_x, 0, clear + body_h + cab_h * (1 - roof), cab_l * (1 - 0.6 * roof), 0.85 * W, cab_h * roof))
    # Hood slope: a thin raised front block; trunk lip at the back.
    parts.append(_box(L / 2 - 0.25 * p["hood_frac"] * L, 0, clear + body_h, 0.5 * p["hood_frac"] * L, 0.9 * W, p["hood_rise"]))
    parts.append(_box(-L / 2 + 0.1 * L, 0, clear + body_h, 0.2 * L, 0.9 * W, p["trunk_rise"]))
    axle = L / 2 - p["overhang"]
    for sx in (1, -1):
        for sy in (1, -1):
            parts.append(_cylinder_y(sx * axle + (0.05 if sx > 0 else 0), sy * (W / 2 - 0.12), r, r, 0.22))
    if p["roof_box"]:
        top = H
        parts.append(_box(cab_x - 0.1, 0, top, 0.45 * cab_l + 0.6, 0.7 * W, 0.32))
    return _merge(parts)


def van_shape(p: dict) -> tuple[np.ndarray, np.ndarray]:
    L, W, H = p["L"], p["W"], p["H"]
    clear, r = p["clearance"], p["wheel_r"]
    parts = [_box(-0.1 * L, 0, clear, 0.8 * L, W, H - clear), _box(0.4 * L, 0, clear, 0.2 * L, W, 0.45 * H)]
    axle = L / 2 - p["overhang"]
    for sx in (1, -1):
        for sy in (1, -1):
            parts.append(_cylinder_y(sx * axle, sy * (W / 2 - 0.12), r, r, 0.25))
    return _merge(parts)


def pedestrian_shape(p: dict) -> tuple[np.ndarray, np.ndarray]:
    H, W = p["H"], p["W"]
    leg = 0.48 * H
    stride = p["stride"]
    parts = [
        _box(stride, 0.09, 0, 0.16, 0.14, leg), _box(-stride, -0.09, 0, 0.16, 0.14, leg),
        _box(0, 0, leg, 0.24, W, 0.36 * H),
        _box(0, 0, leg + 0.37 * H, 0.2, 0.18, H - leg - 0.37 * H),
    ]
    if p["backpack"]:
        parts.append(_box(-0.2, 0, leg + 0.1 * H, 0.14, 0.3, 0.3))
    return _merge(parts)


def cyclist_shape(p: dict) -> tuple[np.ndarray, np.ndarray]:
    L, H, r = p["L"], p["H"], p["wheel_r"]
    parts = [
        _cylinder_y(L / 2 - r, 0, r, r, 0.05, 12), _cylinder_y(-L / 2 + r, 0, r, r, 0.05, 12),
        _box(0, 0, r, L - 2 * r, 0.06, 0.5 * r + 0.1),
        _box(-0.05, 0, r + 0.35, 0.35, 0.4, 0.55),  # rider torso, leaning
        _box(0.1, 0, r + 0.9, 0.2, 0.18, H - r - 0.9),  # head
        _box(-0.05, 0.12, 0.25, 0.12, 0.12, r + 0.15), _box(-0.05, -0.12, 0.25, 0.12, 0.12, r + 0.15),  # legs
    ]
    return _merge(parts)


def random_shape(rng: np.random.Generator, label: str) -> ActorShape:
    if label == "Car":
        p = {
            "L": rng.uniform(3.6, 4.9), "W": rng.uniform(1.6, 1.9), "H": rng.uniform(1.35, 1.6),
            "clearance": rng.uniform(0.12, 0.2), "wheel_r": rng.uniform(0.28, 0.36), "body_frac": rng.uniform(0.5, 0.62),
            "cabin_frac": rng.uniform(0.4, 0.58), "cabin_shift": rng.uniform(-0.12, 0.05), "roof_taper": rng.uniform(0.2, 0.6),
            "hood_frac": rng.uniform(0.2, 0.35), "hood_rise": rng.uniform(0.02, 0.1), "trunk_rise": rng.uniform(0.0, 0.12),
            "overhang": rng.uniform(0.6, 0.95), "roof_box": bool(rng.random() < 0.15),
        }
        v, f = car_shape(p)
        return ActorShape("Car", "Car", v, f, tuple(float(x) for x in p.values()))
    if label in ("Van", "Truck"):
        big = label == "Truck"
        p = {
            "L": rng.uniform(6.0, 9.0) if big else rng.uniform(4.7, 5.6), "W": rng.uniform(2.2, 2.5) if big else rng.uniform(1.85, 2.1),
            "H": rng.uniform(2.8, 3.5) if big else rng.uniform(1.9, 2.4), "clearance": 0.25, "wheel_r": 0.45 if big else 0.36,
            "overhang": rng.uniform(0.9, 1.4),
        }
        v, f = van_shape(p)
        return ActorShape("Car", label, v, f, tuple(float(x) for x in p.values()))
    if label == "Pedestrian":
        p = {"H": rng.uniform(1.55, 1.95), "W": rng.uniform(0.42, 0.55), "stride": rng.uniform(0.0, 0.18), "backpack": bool(rng.random() < 0.3)}
        v, f = pedestrian_shape(p)
        return ActorShape("Pedestrian", "Pedestrian", v, f, tuple(float(x) for x in p.values()))
    if label == "Cyclist":
        p = {"L": rng.uniform(1.6, 1.85), "H": rng.uniform(1.6, 1.85), "wheel_r": rng.uniform(0.3, 0.36)}
        v, f = cyclist_shape(p)
        return ActorShape("Cyclist", "Cyclist", v, f, tuple(float(x) for x in p.values()))
    raise ConfigError(f"unknown actor class {label!r}")


def twin_of(shape: ActorShape, rng: np.random.Generator) -> ActorShape:
    """A near-twin car: the same design with each parameter moved by at most 2 %."""
    keys = ("L", "W", "H", "clearance", "wheel_r", "body_frac", "cabin_frac", "cabin_shift", "roof_taper",
            "hood_frac", "hood_rise", "trunk_rise", "overhang", "roof_box")
    p = dict(zip(keys, shape.params))
    for k in keys[:-1]:
        p[k] *= 1 + rng.uniform(-0.02, 0.02)
    p["roof_box"] = bool(p["roof_box"])
    v, f = car_shape(p)
    return ActorShape("Car", "Car", v, f, tuple(float(x) for x in p.values()))


# ---------------------------------------------------------------- road and trajectories

@dataclass(frozen=True)
class Road:
    """Centre line sampled every ``step`` metres of arc length from ``s0``: (N, 3) x, y, heading."""

    s0: float
    step: float
    samples: np.ndarray

    def pose(self, s: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        i = np.clip((np.asarray(s) - self.s0) / self.step, 0, len(self.samples) - 1.001)
        k = np.floor(i).astype(int)
        a = i - k
        p0, p1 = self.samples[k], self.samples[k + 1]
        x = p0[..., 0] * (1 - a) + p1[..., 0] * a
        y = p0[..., 1] * (1 - a) + p1[..., 1] * a
        h = p0[..., 2] + wrap_angle(p1[..., 2] - p0[..., 2]) * a
        return x - np.sin(h) * d, y + np.cos(h) * d, h


def make_road(rng: np.random.Generator, length: float) -> Road:
    step = 0.5
    s0 = -150.0
    n = int((length - s0) / step) + 2
    curvature = np.zeros(n)
    s = s0 + step * np.arange(n)
    pos = 20.0  # straight first
    while pos < length:
        straight = rng.uniform(30, 90)
        pos += straight
        if rng.random() < 0.6:
            radius = rng.uniform(25, 80)
            angle = rng.uniform(0.3, 1.4)
            arc = radius * angle
            curvature[(s >= pos) & (s < pos + arc)] = rng.choice([-1, 1]) / radius
            pos += arc
    heading = np.cumsum(curvature) * step
    heading -= heading[np.searchsorted(s, 0.0)]
    x = np.cumsum(np.cos(heading)) * step
    y = np.cumsum(np.sin(heading)) * step
    i0 = np.searchsorted(s, 0.0)
    return Road(s0, step, np.stack([x - x[i0], y - y[i0], heading], 1))


def speed_profile(rng: np.random.Generator, times: np.ndarray, v0: float, stop_prob: float) -> np.ndarray:
    """Arc length over time: cruise at v0, maybe brake to a stop, wait, pull away."""
    v = np.full(len(times), v0)
    if rng.random() < stop_prob and len(times) > 20:
        t_brake = rng.uniform(times[0] + 1.0, max(times[0] + 1.5, times[-1] - 2.0))
        decel = rng.uniform(2.0, 4.0)
        wait = rng.uniform(1.0, 4.0)
        t_stop = t_brake + v0 / decel
        v = np.where(times < t_brake, v0, np.maximum(v0 - decel * (times - t_brake), 0.0))
        go = times > t_stop + wait
        v[go] = np.minimum(2.0 * (times[go] - t_stop - wait), v0)
    dt = np.diff(times, prepend=times[0])
    return np.cumsum(v * dt)


@dataclass(frozen=True)
class Actor:
    track_id: int
    shape: ActorShape
    x: np.ndarray  # (F,) world, per frame
    y: np.ndarray
    yaw: np.ndarray
    albedo: float


@dataclass(frozen=True)
class StaticGeometry:
    """Buildings, walls and poles: one mesh per part (12 triangles each) and each part's
    centre (P, 2) and bounding radius (P,), so a frame can take only the parts near the ego."""

    vertices: np.ndarray  # (P, 8, 3) float32
    faces: np.ndarray  # (12, 3) the same box faces for every part
    centres: np.ndarray
    radii: np.ndarray


@dataclass(frozen=True)
class _VehiclePath:
    """A vehicle's shape and path: world x, y, yaw (F,) and road coordinates s, d (F,)."""

    shape: ActorShape
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    s: np.ndarray
    d: np.ndarray
    kind: str  # "twin", "parked" or "driving"
    speed: float
    direction: int


def _heading_from_motion(x, y, fallback):
    # One sample has no motion to differentiate (a one-frame sequence): the fallback heading.
    dx, dy = (np.gradient(x), np.gradient(y)) if len(x) > 1 else (np.zeros_like(x), np.zeros_like(y))
    moving = np.hypot(dx, dy) > 0.02
    yaw = np.where(moving, np.arctan2(dy, dx), np.nan)
    # Hold the last heading while stopped.
    last = fallback[0]
    out = np.empty_like(x)
    for i in range(len(x)):
        if not np.isnan(yaw[i]):
            last = yaw[i]
        elif i == 0:
            last = fallback[0]
        out[i] = last
    return out


# ---------------------------------------------------------------- the world of one sequence

class World:
    """Road, static geometry, ego trajectory and actors of one simulated sequence."""

    LANES_FORWARD = (-1.75, -5.25)
    LANES_BACKWARD = (1.75, 5.25)

    def __init__(self, config: SimConfig, seed: int, sequence_id: int):
        self.config = config
        self.seed = seed
        self.sequence_id = sequence_id
        rng = np.random.default_rng([seed, sequence_id, 0xC0FFEE])
        n = config.frames
        self.times = np.arange(n) * config.frame_period
        ego_speed = rng.uniform(7.0, 13.0)
        ego_s = speed_profile(rng, self.times, ego_speed, stop_prob=0.35)
        self.road = make_road(rng, float(ego_s[-1]) + 250.0)
        ex, ey, eh = self.road.pose(ego_s, np.full(n, -1.75))
        self.ego_x, self.ego_y, self.ego_yaw = ex, ey, eh
        self.static = self._static_geometry(rng, float(ego_s[-1]))
        self.actors = self._actors(rng, ego_s)

    # -- static
    def _static_geometry(self, rng, s_end: float) -> StaticGeometry:
        parts, albedo = [], []

        def add(v, f, a):
            parts.append((v, f))
            albedo.append(np.full(len(f), a))

        # The ground is the plane z = 0, intersected analytically (huge triangles slow the BVH).
        s = -80.0
        while s < s_end + 150:
            for side in (-1, 1):
                kind = rng.random()
                x, y, h = self.road.pose(np.array(s), np.array(side * rng.uniform(13, 22)))
                if kind < 0.55:  # building
                    v, f = _box(0, 0, 0, rng.uniform(8, 25), rng.uniform(6, 12), rng.uniform(4, 15))
                    add(_place(v, float(x), float(y), float(h)), f, rng.uniform(0.2, 0.45))
                elif kind < 0.75:  # wall
                    xw, yw, hw = self.road.pose(np.array(s), np.array(side * 10.5))
                    v, f = _box(0, 0, 0, rng.uniform(6, 15), 0.3, rng.uniform(1.0, 2.2))
                    add(_place(v, float(xw), float(yw), float(hw)), f, 0.35)
            s += rng.uniform(12, 28)
        s = -60.0
        while s < s_end + 120:  # poles
            for side in (-1, 1):
                if rng.random() < 0.5:
                    x, y, h = self.road.pose(np.array(s), np.array(side * 8.8))
                    v, f = _box(0, 0, 0, 0.25, 0.25, rng.uniform(4, 7))
                    add(_place(v, float(x), float(y), float(h)), f, 0.5)
            s += rng.uniform(18, 35)
        verts = np.stack([v for v, _ in parts]).astype(np.float32)
        return StaticGeometry(verts, _BOX_FACES, verts[:, :, :2].mean(1), np.linalg.norm(verts[:, :, :2] - verts[:, :, :2].mean(1, keepdims=True), axis=2).max(1))

    # -- actors
    def _labels(self, rng, n: int) -> list[str]:
        classes = self.config.classes
        pool, weights = [], []
        if "Car" in classes:
            pool += ["Car"]
            weights += [0.62]
            if self.config.vans_and_trucks:
                pool += ["Van", "Truck"]
                weights += [0.07, 0.03]
        if "Pedestrian" in classes:
            pool.append("Pedestrian")
            weights.append(0.18)
        if "Cyclist" in classes:
            pool.append("Cyclist")
            weights.append(0.10)
        w = np.array(weights) / sum(weights)
        return [pool[i] for i in rng.choice(len(pool), size=n, p=w)]

    def _actors(self, rng, ego_s: np.ndarray) -> list[Actor]:
        cfg = self.config
        n_frames = cfg.frames
        t = self.times
        actors: list[Actor] = []
        cars: list[tuple[ActorShape, float, float, float, int]] = []  # shape, s0, d, v, direction
        labels = self._labels(rng, cfg.actors)
        walkers: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []  # the current group's members still to place
        # Vehicles placed so far, as (s, d) per frame in road coordinates and (length, width): a
        # vehicle that would overlap one of them in any frame is left out (vehicles do not
        # drive through each other; on KITTI no two cars' centres are within 2 m).
        vehicles: list[tuple[np.ndarray, np.ndarray, float, float]] = []

        def clear(s, d, size) -> bool:
            s, d = np.broadcast_to(s, (n_frames,)), np.broadcast_to(d, (n_frames,))
            for s2, d2, l2, w2 in vehicles:
                if np.any((np.abs(s - s2) < (size[0] + l2) / 2 + 0.5) & (np.abs(d - d2) < (size[1] + w2) / 2 + 0.2)):
                    return False
            vehicles.append((s, d, float(size[0]), float(size[1])))
            return True

        for label in labels:
            shape = random_shape(rng, label)
            if label in ("Car", "Van", "Truck"):
                # Up to 8 tries at a free place; a vehicle that finds none is left out.
                for _ in range(8):
                    path = self._vehicle(rng, shape, label, ego_s, cars)
                    if clear(path.s, path.d, path.shape.size):
                        break
                else:
                    continue
                shape, x, y, yaw = path.shape, path.x, path.y, path.yaw
                if label == "Car" and path.kind == "driving":
                    cars.append((shape, float(path.s[0]), float(path.d[0]), path.speed, path.direction))
            elif label == "Pedestrian":
                if not walkers:  # a new group; its other members are the next pedestrians drawn
                    walkers = self._pedestrian_group(rng, ego_s, 1 + int(rng.poisson(cfg.pedestrian_group_mean)))
                x, y, yaw = walkers.pop(0)
            else:  # cyclist on the lane edge
                direction = 1 if rng.random() < 0.6 else -1
                d = -3.9 if direction > 0 else 3.9
                s = ego_s[0] + rng.uniform(-10, 100) + direction * rng.uniform(3.0, 7.0) * t
                dd = np.full(n_frames, d + rng.uniform(-0.3, 0.3))
                x, y, yaw = self._world_track(s, dd, direction)
            actors.append(Actor(len(actors), shape, x, y, wrap_angle(yaw), float(rng.uniform(0.3, 0.8))))
        return actors

    def _vehicle(self, rng, shape: ActorShape, label: str, ego_s: np.ndarray, cars: list) -> "_VehiclePath":
        """One try at a vehicle's path: a car's near-twin beside its original (``twin_fraction``
        of cars), a parked vehicle (15 %) or one driving in a lane, braking, stopping, changing
        lanes."""
        cfg, t, n_frames = self.config, self.times, self.config.frames
        if label == "Car" and cars and rng.random() < cfg.twin_fraction:
            base, bs0, bd, bv, bdir = cars[int(rng.integers(len(cars)))]
            twin = twin_of(base, rng)
            # Close parallel traffic: the twin drives beside its original.
            lanes = self.LANES_FORWARD if bdir > 0 else self.LANES_BACKWARD
            d = lanes[1] if bd == lanes[0] else lanes[0]
            s = bs0 + rng.uniform(-4, 4) + bdir * bv * t
            dd = np.full(n_frames, d)
            x, y, yaw = self._world_track(s, dd, bdir)
            return _VehiclePath(twin, x, y, yaw, s, dd, "twin", bv, bdir)
        parked = rng.random() < 0.15
        direction = 1 if rng.random() < 0.6 else -1
        s0 = float(ego_s[0] + rng.uniform(-30, 110) if direction > 0 else ego_s[0] + rng.uniform(10, 180))
        if parked:
            d = float(rng.choice([-8.0, 8.0]))
            s = np.full(n_frames, s0)
            dd = np.full(n_frames, d)
            x, y, _ = self.road.pose(s, dd)
            yaw = self.road.pose(s, dd)[2] + (0 if d < 0 else np.pi)
            return _VehiclePath(shape, x, y, yaw, s, dd, "parked", 0.0, direction)
        lanes = self.LANES_FORWARD if direction > 0 else self.LANES_BACKWARD
        d0 = float(rng.choice(lanes))
        v = rng.uniform(5.0, 15.0)
        s = s0 + direction * speed_profile(rng, t, v, stop_prob=0.25)
        dd = np.full(n_frames, d0)
        if rng.random() < 0.3:  # lane change
            other = lanes[1] if d0 == lanes[0] else lanes[0]
            tc = rng.uniform(0, max(t[-1] - 1, 0.5))
            a = np.clip((t - tc) / 3.0, 0, 1)
            dd = d0 + (other - d0) * (3 * a**2 - 2 * a**3)
        x, y, yaw = self._world_track(s, dd, direction)
        return _VehiclePath(shape, x, y, yaw, s, dd, "driving", v, direction)

    def _pedestrian_group(self, rng, ego_s: np.ndarray, size: int) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """(x, y, yaw) per frame of each of ``size`` pedestrians walking together: across the
        road (35 %) or along a sidewalk, the others 0.6-1.1 m beside and a little behind or
        ahead of the first (KITTI's pedestrians walk in groups: 63 % have another within 2 m)."""
        t, n_frames = self.times, self.config.frames
        offsets = [(0.0, 0.0)] + [(rng.choice([-1, 1]) * rng.uniform(0.6, 1.1) * ((k + 1) // 2), rng.uniform(-0.6, 0.6))
                                  for k in range(1, size)]
        out = []
        if rng.random() < 0.35:  # crossing the road: beside each other along the road
            s_c = float(ego_s[0] + rng.uniform(15, 70))
            side = rng.choice([-1, 1])
            tc = rng.uniform(-3, max(t[-1] - 4, 0))
            speed = rng.uniform(1.0, 1.7)
            for beside, behind in offsets:
                dd = side * (9.0 + behind - np.clip(t - tc, 0, None) * speed)
                dd = np.maximum(dd, -9.0 + behind) if side > 0 else np.minimum(dd, 9.0 - behind)
                s = np.full(n_frames, s_c + beside)
                x, y, _ = self.road.pose(s, dd)
                out.append((x, y, _heading_from_motion(x, y, self.road.pose(s, dd)[2] - side * np.pi / 2)))
        else:  # along a sidewalk: beside each other across it
            direction = rng.choice([-1, 1])
            d = float(rng.choice([-7.2, 7.2]) + rng.uniform(-0.6, 0.6))
            s0, speed = ego_s[0] + rng.uniform(-10, 90), rng.uniform(0.8, 1.8)
            for beside, behind in offsets:
                s = s0 + behind + direction * speed * t
                out.append(self._world_track(s, np.full(n_frames, d + beside), direction))
        return out

    def _world_track(self, s, d, direction):
        x, y, h = self.road.pose(s, d)
        yaw = _heading_from_motion(x, y, h + (0 if direction > 0 else np.pi))
        return x, y, yaw


def _place(v: np.ndarray, x: float, y: float, yaw: float, z: float = 0.0) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    out = np.empty_like(v, dtype=np.float64)
    out[:, 0] = c * v[:, 0] - s * v[:, 1] + x
    out[:, 1] = s * v[:, 0] + c * v[:, 1] + y
    out[:, 2] = v[:, 2] + z
    return out


# ---------------------------------------------------------------- sensing

def ray_directions(lidar: LidarConfig) -> np.ndarray:
    """(beams * azimuth_steps, 3) unit directions in the sensor frame, beam-major."""
    el = np.deg2rad(np.linspace(lidar.elevation_top_deg, lidar.elevation_bottom_deg, lidar.beams))
    az = np.linspace(np.pi, -np.pi, lidar.azimuth_steps, endpoint=False)
    ce = np.cos(el)[:, None]
    d = np.stack([ce * np.cos(az)[None], ce * np.sin(az)[None], np.repeat(np.sin(el)[:, None], len(az), 1)], -1)
    return d.reshape(-1, 3).astype(np.float32)


@dataclass(frozen=True)
class PersistentFalsePositives:
    """One class's persistent false positives of a sequence: alive in frames [birth, death),
    at world ``xy`` (E, 2) with world ``yaw`` (E,) and size l, w, h (E, 3)."""

    birth: np.ndarray
    death: np.ndarray
    xy: np.ndarray
    yaw: np.ndarray
    size: np.ndarray


@dataclass(frozen=True)
class SimFrame:
    """One simulated frame. points (N, 4) sensor frame; gt and detections are :class:`Boxes` in
    the sensor (LiDAR) frame; ego_pose (4, 4) world-from-LiDAR."""

    index: int
    timestamp: float
    points: np.ndarray
    gt: Boxes
    detections: Boxes
    ego_pose: np.ndarray


class Simulator:
    """Frames of one sequence of a :class:`World`."""

    def __init__(self, world: World, detector: DetectorModel | None = None):
        import open3d as o3d

        self._o3d = o3d
        self.world = world
        self.config = world.config
        self.detector = detector or DetectorModel.default()
        self.calibration = Calibration.identity()
        self.directions = ray_directions(self.config.lidar)
        rays = np.zeros((len(self.directions), 6), np.float32)
        rays[:, 3:] = self.directions
        self.rays = o3d.core.Tensor(rays)  # from the sensor origin, in the sensor frame
        down = self.directions[:, 2] < -1e-6
        self.t_ground = np.full(len(self.directions), np.inf, np.float32)
        self.t_ground[down] = -self.config.lidar.sensor_height / self.directions[down, 2]

    def ego_pose(self, i: int) -> np.ndarray:
        w = self.world
        c, s = math.cos(w.ego_yaw[i]), math.sin(w.ego_yaw[i])
        pose = np.eye(4)
        pose[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
        pose[:3, 3] = (w.ego_x[i], w.ego_y[i], self.config.lidar.sensor_height)
        return pose

    def scene(self, i: int):
        """The frame's raycasting scene in the sensor frame: the static parts within range
        (geometry 0) and the actors within range (geometry k + 1 for ``near[k]``).
        Returns (scene, near). Moving the few thousand vertices keeps the 131k rays fixed."""
        o3d, w, lidar = self._o3d, self.world, self.config.lidar
        ox, oy, oyaw = w.ego_x[i], w.ego_y[i], w.ego_yaw[i]
        c, s = math.cos(oyaw), math.sin(oyaw)
        h = lidar.sensor_height

        def to_sensor(v: np.ndarray) -> np.ndarray:
            out = np.empty(v.shape, np.float32)
            dx, dy = v[..., 0] - ox, v[..., 1] - oy
            out[..., 0] = c * dx + s * dy
            out[..., 1] = -s * dx + c * dy
            out[..., 2] = v[..., 2] - h
            return out

        near = [a for a in w.actors if math.hypot(a.x[i] - ox, a.y[i] - oy) < lidar.max_range]
        st = w.static
        close = np.hypot(st.centres[:, 0] - ox, st.centres[:, 1] - oy) < lidar.max_range + st.radii
        scene = o3d.t.geometry.RaycastingScene()
        n_parts = int(close.sum())
        if n_parts:
            faces = (st.faces[None] + 8 * np.arange(n_parts)[:, None, None]).reshape(-1, 3)
            scene.add_triangles(o3d.core.Tensor(to_sensor(st.vertices[close]).reshape(-1, 3)), o3d.core.Tensor(faces.astype(np.uint32)))
        else:  # keep the ids aligned: a tiny triangle far below the ground
            scene.add_triangles(o3d.core.Tensor(np.float32([[0, 0, -1e4], [1, 0, -1e4], [0, 1, -1e4]])), o3d.core.Tensor(np.uint32([[0, 1, 2]])))
        for a in near:
            v = to_sensor(_place(a.shape.vertices, a.x[i], a.y[i], a.yaw[i]))
            scene.add_triangles(o3d.core.Tensor(v), o3d.core.Tensor(a.shape.faces.astype(np.uint32)))
        return scene, near

    cast_threads = 2
    """Threads of a frame's raycasting (nthreads=0, open3d's auto, was slower than the two cores
    here); 1 where sequences are simulated side by side (:func:`write_dataset`). The hits do
    not depend on it."""

    def _cast(self, scene, rays):
        out = scene.cast_rays(rays, nthreads=self.cast_threads)
        return out["t_hit"].numpy(), out["geometry_ids"].numpy(), out["primitive_normals"].numpy()

    def frame(self, i: int) -> SimFrame:
        w, lidar = self.world, self.config.lidar
        rng = np.random.default_rng([w.seed, w.sequence_id, i])
        pose = self.ego_pose(i)
        scene, near = self.scene(i)
        t_hit, gid_scene, n_scene = self._cast(scene, self.rays)
        t_ground = self.t_ground
        on_ground = t_ground < t_hit
        t_hit = np.where(on_ground, t_ground, t_hit)
        gid = np.where(on_ground | ~np.isfinite(t_hit), 0, gid_scene.astype(np.int64))
        hit = t_hit < lidar.max_range
        n_full = np.bincount(gid[hit], minlength=len(near) + 1)[1:]
        hit &= rng.random(len(t_hit)) >= lidar.dropout
        idx = np.nonzero(hit)[0]
        t = t_hit[idx] + rng.normal(0, lidar.range_noise_std, len(idx)).astype(np.float32)
        g = gid[idx]
        # Intensity: albedo times incidence, plus a little noise.
        normal = n_scene[idx]
        normal[on_ground[idx]] = (0.0, 0.0, 1.0)
        d = self.directions[idx]
        cos_inc = np.abs(np.einsum("ij,ij->i", normal, d))
        albedo = np.r_[0.2, [a.albedo for a in near]][g]
        points = np.empty((len(idx), 4), np.float32)
        points[:, :3] = d * t[:, None]
        points[:, 3] = np.clip(albedo * (0.3 + 0.7 * cos_inc) + rng.normal(0, 0.02, len(idx)), 0, 1)

        gt = self._ground_truth(i, near, pose, n_full, points)
        dets = self._detect(rng, gt, points, i)
        dets = replace(dets, frames=np.full(len(dets), i, np.int64))
        return SimFrame(i, float(w.times[i]), points, gt, dets, pose)

    def _box_rays(self, boxes: np.ndarray) -> np.ndarray:
        """Per box (K, 7) in the sensor frame, how many rays cross it (slab test on every other
        beam and column of its azimuth window, times 4): the rays that would meet the actor with
        nothing in front, the baseline of its visibility."""
        n_az, beams = self.config.lidar.azimuth_steps, self.config.lidar.beams
        out = np.zeros(len(boxes), np.int64)
        for k, b in enumerate(boxes):
            cols = self._box_columns(b)
            idx = (np.arange(0, beams, 2)[:, None] * n_az + np.nonzero(cols)[0][None, ::2]).ravel()
            d = self.directions[idx]
            c, s = math.cos(b[3]), math.sin(b[3])
            o = np.array([-(c * b[0] + s * b[1]), -(-s * b[0] + c * b[1]), -b[2]], np.float32)
            dl = np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], d[:, 2]], 1)
            dl[dl == 0] = 1e-12
            half = (b[4:7] / 2).astype(np.float32)
            t1 = (-half - o) / dl
            t2 = (half - o) / dl
            tmin = np.minimum(t1, t2).max(1)
            tmax = np.maximum(t1, t2).min(1)
            out[k] = 4 * int(np.count_nonzero((tmax >= np.maximum(tmin, 0)) & (tmin < self.config.lidar.max_range)))
        return out

    def _box_columns(self, box: np.ndarray) -> np.ndarray:
        """Azimuth columns (bool, azimuth_steps) that a sensor-frame box covers."""
        n_az = self.config.lidar.azimuth_steps
        cols = np.zeros(n_az, bool)
        r = 0.5 * float(np.hypot(box[4], box[5])) + 0.3
        dist = max(float(np.hypot(box[0], box[1])), 1e-3)
        half = math.asin(min(1.0, r / dist)) if dist > r else math.pi
        az = math.atan2(box[1], box[0])
        # Column k looks at azimuth pi - 2 pi k / n_az.
        k0 = int(math.floor((math.pi - (az + half)) / (2 * math.pi) * n_az))
        k1 = int(math.ceil((math.pi - (az - half)) / (2 * math.pi) * n_az))
        cols[np.arange(k0, k1 + 1) % n_az] = True
        return cols

    def _ground_truth(self, i, near, pose, n_full, points) -> Boxes:
        cfg = self.config
        inv = np.linalg.inv(pose)
        rows, labels, ids, occl, kept = [], [], [], [], []
        for k, a in enumerate(near):
            size = a.shape.size
            c = a.shape.centre
            cx = a.x[i] + math.cos(a.yaw[i]) * c[0] - math.sin(a.yaw[i]) * c[1]
            cy = a.y[i] + math.sin(a.yaw[i]) * c[0] + math.cos(a.yaw[i]) * c[1]
            p = inv @ np.array([cx, cy, c[2], 1.0])
            dist = math.hypot(p[0], p[1])
            if dist > cfg.label_range or abs(math.atan2(p[1], p[0])) > math.radians(cfg.fov_deg / 2) or p[0] < 1.0:
                continue
            yaw = wrap_angle(a.yaw[i] - self.world.ego_yaw[i])
            kept.append(k)
            rows.append([p[0], p[1], p[2], yaw, size[0], size[1], size[2]])
            labels.append(a.shape.label)
            ids.append(a.track_id)
        n_box = self._box_rays(np.array(rows).reshape(-1, 7))
        for j, k in enumerate(kept):
            # Visible share of the rays that cross the box (a mesh fills ~60-80 % of its box).
            frac = n_full[k] / n_box[j] if n_box[j] else 0.0
            occl.append(0 if frac >= 0.45 else 1 if frac >= 0.2 else 2 if n_full[k] > 0 else 3)
        params = np.array(rows).reshape(-1, 7)
        # Only points ahead and within the label range can fall in a labelled box.
        ahead = points[(points[:, 0] > 0) & (np.abs(points[:, 1]) < cfg.label_range + 5) & (points[:, 0] < cfg.label_range + 5)]
        n_pts = np.array([len(i) for i in points_in_boxes_index(ahead, params)], np.int64)
        return Boxes(
            params, np.array(labels, dtype=str), track_ids=np.array(ids, np.int64), frames=np.full(len(rows), i),
            bbox2d=project_to_image(params, self.calibration, IMAGE_SIZE), truncation=np.zeros(len(rows)),
            occlusion=np.array(occl, np.int64), num_points=n_pts,
        )

    def _clutter_points(self, points: np.ndarray, gt: Boxes) -> np.ndarray:
        """Indices of above-ground points in view, 4-50 m away, outside every truth box."""
        rng_xy = np.hypot(points[:, 0], points[:, 1])
        cand = (points[:, 0] > 2) & (rng_xy > 4) & (rng_xy < 50) & (points[:, 2] > -1.5)
        cand &= np.abs(np.arctan2(points[:, 1], points[:, 0])) < math.radians(self.config.fov_deg / 2)
        idx = np.nonzero(cand)[0]
        if len(gt) and len(idx):
            idx = idx[~points_in_boxes(points[idx], gt.params, margin=1.2).any(0)]
        return idx

    @cached_property
    def persistent_false_positives(self) -> dict[str, "PersistentFalsePositives"]:
        """Per class, the false positives that stay on one static thing (a wall, a pole, a
        building's face) for a while, drawn once per sequence from its own random stream:
        births Poisson at ``fp_per_frame * share / frames`` a frame, lifetimes geometric with
        mean ``fp_persistent_frames``, each on a static part in view at its birth."""
        w, cfg = self.world, self.config
        rng = np.random.default_rng([w.seed, w.sequence_id, 0xFA15E])
        n = cfg.frames
        out = {}
        for c in cfg.classes:
            model = self.detector.classes[c]
            rate = model.fp_per_frame * model.fp_persistent_share / model.fp_persistent_frames
            births = np.repeat(np.arange(n), rng.poisson(rate, n)) if rate > 0 else np.zeros(0, np.int64)
            lifetimes = rng.geometric(1.0 / model.fp_persistent_frames, len(births))
            xy = np.array([self._static_spot(rng, int(f)) for f in births]).reshape(-1, 2)
            size = np.asarray(model.mean_size) * (1 + rng.normal(0, 0.1, (len(births), 3)))
            out[c] = PersistentFalsePositives(births, births + lifetimes, xy, rng.uniform(-np.pi, np.pi, len(births)),
                                              np.maximum(size, 0.2))
        return out

    def _static_spot(self, rng, i: int) -> tuple[float, float]:
        """A world point (x, y) on the face, toward the ego, of a static part in view at frame
        ``i`` (4-50 m, inside the field of view); a point in view at 4-50 m when none is."""
        w = self.world
        ox, oy, oyaw = w.ego_x[i], w.ego_y[i], w.ego_yaw[i]
        foot = w.static.vertices[:, :4, :2].astype(np.float64)  # (P, 4, 2) footprints
        d = w.static.centres - (ox, oy)
        dist = np.hypot(d[:, 0], d[:, 1])
        bearing = np.abs(wrap_angle(np.arctan2(d[:, 1], d[:, 0]) - oyaw))
        ok = np.nonzero((dist > 4) & (dist < 50) & (bearing < math.radians(self.config.fov_deg / 2) * 0.9))[0]
        if len(ok) == 0:
            r, a = rng.uniform(4, 50), oyaw + rng.uniform(-1, 1) * math.radians(self.config.fov_deg / 2) * 0.9
            return ox + r * math.cos(a), oy + r * math.sin(a)
        corners = foot[int(ok[rng.integers(len(ok))])]
        near = np.argsort(np.hypot(corners[:, 0] - ox, corners[:, 1] - oy))[:2]
        p = corners[near[0]] + rng.uniform(0, 1) * (corners[near[1]] - corners[near[0]])
        return float(p[0]), float(p[1])

    def _persistent_boxes(self, i: int, c: str, rng) -> np.ndarray:
        """(K, 7) sensor-frame boxes of class ``c``'s persistent false positives alive and in
        view at frame ``i``, with the class's detection noise on centre and yaw."""
        fp = self.persistent_false_positives[c]
        alive = np.nonzero((fp.birth <= i) & (i < fp.death))[0]
        if len(alive) == 0:
            return np.zeros((0, 7))
        w, model = self.world, self.detector.classes[c]
        cos, sin = math.cos(w.ego_yaw[i]), math.sin(w.ego_yaw[i])
        dx, dy = fp.xy[alive, 0] - w.ego_x[i], fp.xy[alive, 1] - w.ego_y[i]
        x, y = cos * dx + sin * dy, -sin * dx + cos * dy
        keep = (x > 2) & (np.hypot(x, y) > 4) & (np.abs(np.arctan2(y, x)) < math.radians(self.config.fov_deg / 2))
        std = np.asarray(model.error_std)
        k = int(keep.sum())
        size = fp.size[alive][keep]
        return np.column_stack([
            x[keep] + rng.normal(0, std[0], k), y[keep] + rng.normal(0, std[1], k),
            -self.config.lidar.sensor_height + size[:, 2] / 2,
            wrap_angle(fp.yaw[alive][keep] - w.ego_yaw[i] + rng.normal(0, std[3], k)), size,
        ])

    def _detect(self, rng, gt: Boxes, points: np.ndarray, i: int = 0) -> Boxes:
        """The simulated detector: misses, noise, yaw flips, scores, false positives (on
        clutter points of the frame, and the persistent ones of frame ``i``)."""
        rows, names, scores = [], [], []
        clutter = None
        # Its own stream per frame: the persistent false positives leave the others' draws as they were.
        rng_persistent = np.random.default_rng([self.world.seed, self.world.sequence_id, i, 0xFA15E])
        for c in self.config.classes:
            model = self.detector.classes[c]
            sel = np.nonzero(gt.class_names == c)[0]
            if len(sel):
                occ = gt.occlusion[sel]
                dist = np.hypot(gt.params[sel, 0], gt.params[sel, 1])
                rate = np.where((occ <= 2) & (gt.num_points[sel] >= 3), model.rate(occ, dist), 0.0)
                found = rng.random(len(sel)) < rate
                noise = rng.normal(0, 1, (len(sel), 7)) * np.asarray(model.error_std)
                flip = rng.random(len(sel)) < model.flip_rate
                tp_mean = np.asarray(model.tp_score)[np.clip(occ, 0, 2)]
                score = tp_mean[:, 0] + tp_mean[:, 1] * rng.normal(0, 1, len(sel))
                for j, k in enumerate(sel):
                    if not found[j]:
                        continue
                    b = gt.params[k] + noise[j]
                    b[4:7] = np.maximum(b[4:7], 0.2)
                    b[3] = wrap_angle(b[3] + (np.pi if flip[j] else 0.0))
                    rows.append(b)
                    names.append(c)
                    scores.append(score[j])
            for b in self._persistent_boxes(i, c, rng_persistent):
                rows.append(b)
                names.append(c)
                scores.append(model.fp_score[0] + model.fp_score[1] * rng_persistent.normal())
            # The other false positives, on clutter: boxes on LiDAR points in view in no truth box.
            n_fp = rng.poisson(model.fp_per_frame * (1.0 - model.fp_persistent_share))
            if n_fp:
                if clutter is None:
                    clutter = self._clutter_points(points, gt)
                idx = clutter
                for _ in range(n_fp if len(idx) else 0):
                    p = points[idx[rng.integers(len(idx))]]
                    size = np.asarray(model.mean_size) * (1 + rng.normal(0, 0.1, 3))
                    rows.append(np.r_[p[0], p[1], -self.config.lidar.sensor_height + size[2] / 2, rng.uniform(-np.pi, np.pi), np.maximum(size, 0.2)])
                    names.append(c)
                    scores.append(model.fp_score[0] + model.fp_score[1] * rng.normal())
        params = np.array(rows).reshape(-1, 7)
        return Boxes(
            params, np.array(names, dtype=str), scores=np.array(scores), frames=np.full(len(rows), -1),
            bbox2d=project_to_image(params, self.calibration, IMAGE_SIZE),
        )


# ---------------------------------------------------------------- sequences and datasets

DETECTION_SOURCE = "simulated"


@dataclass(frozen=True)
class SimulatedSequenceSource(SequenceSource):
    """A simulated sequence by its configuration and seed: a Ray task simulates it where it
    runs, so a world of any size is pseudo-labelled without writing a point cloud."""

    config: SimConfig
    seed: int
    sequence_id: int = 0

    def open(self) -> SimulatedSequence:
        return SimulatedSequence(self.config, self.seed, self.sequence_id)


class SimulatedSequence:
    """A simulated sequence in memory, with the :class:`~ssda_core.data.base.Sequence` interface.
    Frames are simulated on demand (points are not kept); the ground truth and detections of
    the whole sequence are simulated once, when first asked for."""

    def __init__(self, config: SimConfig = SimConfig(), seed: int = 0, sequence_id: int = 0, detector: DetectorModel | None = None):
        self.config = config
        self.seed = check_seed(seed)
        self.sequence_id = sequence_id
        self.name = f"{sequence_id:04d}"
        self.world = World(config, seed, sequence_id)
        self.simulator = Simulator(self.world, detector)
        self.calibration = self.simulator.calibration
        self.image_size = IMAGE_SIZE
        self.detection_sources = (DETECTION_SOURCE,)
        self._tables: tuple[Boxes, Boxes] | None = None

    @property
    def num_frames(self) -> int:
        return self.config.frames

    def __len__(self) -> int:
        return self.num_frames

    @property
    def timestamps(self) -> np.ndarray:
        return self.world.times

    @property
    def has_points(self) -> bool:
        return True

    def simulate(self, i: int) -> SimFrame:
        return self.simulator.frame(i)

    def _ensure_tables(self, progress=None) -> tuple[Boxes, Boxes]:
        if self._tables is None:
            gts, dets = [], []
            for i in range(self.num_frames):
                f = self.simulate(i)
                gts.append(f.gt)
                dets.append(f.detections)
                if progress is not None:
                    progress()
            self._tables = (Boxes.concatenate(gts), Boxes.concatenate(dets))
        return self._tables

    @property
    def gt(self) -> Boxes:
        return self._ensure_tables()[0]

    def detections(self, source: str = DETECTION_SOURCE) -> Boxes:
        if source != DETECTION_SOURCE:
            raise ConfigError(f"simulated sequence {self.name}: no detection source {source!r}; it has {DETECTION_SOURCE!r}")
        return self._ensure_tables()[1]

    def __iter__(self):
        for i in range(self.num_frames):
            yield self[i]

    def __getitem__(self, index: int):
        from ssda_core.data.base import Frame

        if not 0 <= index < self.num_frames:
            raise IndexError(f"sequence {self.name} has frames 0..{self.num_frames - 1}, not {index}")
        f = self.simulate(index)
        return Frame(
            index=index, timestamp=f.timestamp, load_points=lambda: f.points, gt=f.gt,
            detections={DETECTION_SOURCE: f.detections}, ego_pose=f.ego_pose,
        )


def split_ids(n: int) -> dict[str, list[int]]:
    """The train / val / test split of a simulated world of ``n`` sequences.

    Args:
        n: the number of sequences.

    Returns:
        Split name -> sequence ids: the last fifth (at least one) is test, the fifth before it
        val, the rest train; with fewer than three sequences every split reuses what there is.

    Example:
        >>> split_ids(10)
        {'train': [0, 1, 2, 3, 4, 5], 'val': [6, 7], 'test': [8, 9]}
        >>> split_ids(2)
        {'train': [0, 1], 'val': [1], 'test': [1]}
    """
    ids = list(range(n))
    if n < 3:
        return {"train": ids, "val": ids[-1:], "test": ids[-1:]}
    k = max(1, round(n * 0.2))
    return {"train": ids[: n - 2 * k], "val": ids[n - 2 * k: n - k], "test": ids[n - k:]}


def _near_box_radius(boxes: np.ndarray) -> np.ndarray:
    return NEAR_BOX_SCALE * 0.5 * np.hypot(boxes[:, L], boxes[:, W]) + NEAR_BOX_PAD


def points_near_boxes(points: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """The points (in their order) within the near-box cylinder of any of ``boxes`` (M, 7): what
    a world written with ``points="near-boxes"`` keeps of a frame.

    Example:
        >>> pts = np.array([[0.0, 0, 0, 1], [30.0, 0, 0, 1], [2.5, 0, 9, 1]], np.float32)
        >>> points_near_boxes(pts, np.array([[0.0, 0, 0, 0, 2, 2, 2]]))[:, 0].tolist()  # radius 1.5 x 1.41 + 1
        [0.0, 2.5]
    """
    boxes = np.asarray(boxes, np.float64).reshape(-1, 7)
    if len(boxes) == 0:
        return points[:0]
    radius = _near_box_radius(boxes)
    # The grid's cells drop most of a sweep at once; its 5 cm of slack (a cell is at least
    # 0.5 m; float32 cell indices are off by 1e-5 of one) keeps every point the exact test keeps.
    candidates = _near_boxes(points, boxes, radius + 0.05)
    xy = points[candidates, :2].astype(np.float64)
    keep = np.zeros(len(points), bool)
    for b, r in zip(boxes, radius):
        near = np.nonzero((np.abs(xy[:, 0] - b[0]) <= r) & (np.abs(xy[:, 1] - b[1]) <= r))[0]
        keep[candidates[near[np.hypot(xy[near, 0] - b[0], xy[near, 1] - b[1]) <= r]]] = True
    return points[keep]


def boxes_covered(stored: np.ndarray, boxes: np.ndarray, margin: float) -> np.ndarray:
    """(N,) bool: whether each of ``boxes`` scaled by ``margin`` lies inside one near-box
    cylinder of the ``stored`` boxes (M, 7) (a centimetre to spare for the label files' rounding):
    where it does, a crop of it from a near-box world is the crop from the whole sweep.

    Example:
        >>> stored = np.array([[0.0, 0, 0, 0, 4, 2, 1.5]])
        >>> boxes_covered(stored, np.array([[0.5, 0, 0, 1.5, 4, 2, 1.5], [9.0, 0, 0, 0, 4, 2, 1.5]]), 1.1).tolist()
        [True, False]
    """
    stored, boxes = np.asarray(stored, np.float64).reshape(-1, 7), np.asarray(boxes, np.float64).reshape(-1, 7)
    if len(stored) == 0:
        return np.zeros(len(boxes), bool)
    reach = np.hypot(boxes[:, None, 0] - stored[None, :, 0], boxes[:, None, 1] - stored[None, :, 1]) \
        + margin * 0.5 * np.hypot(boxes[:, L], boxes[:, W])[:, None]
    return (reach + 0.01 <= _near_box_radius(stored)[None, :]).any(axis=1)


def near_box_world(root) -> dict | None:
    """A world's ``simulation.json`` where it was written with ``points="near-boxes"`` (else None)."""
    from pathlib import Path

    path = Path(root) / "simulation.json"
    if not path.exists():
        return None
    meta = read_json(path)
    return meta if isinstance(meta, dict) and str(meta.get("points", "all")).startswith("near-boxes") else None


def whole_points(root, sequence_id: int, frame: int) -> np.ndarray:
    """The whole points of written frame ``frame`` of a near-box world, simulated again from its
    seed and configuration (its sweeps aggregated as when it was written): the same bytes the
    whole world would hold (a test).

    Example:
        >>> import tempfile
        >>> from ssda_core.data import open_dataset
        >>> root = write_dataset(tempfile.mkdtemp() + "/w", 1, SimConfig(frames=2, actors=3), points="near-boxes")
        >>> len(whole_points(root, 0, 1)) > len(open_dataset(root).sequence(0)[1].points)
        True
    """
    return _key_frame_points(*_simulated_again(root, sequence_id), frame)


def _simulated_again(root, sequence_id: int) -> tuple[SimulatedSequence, int, int]:
    """Sequence ``sequence_id`` of the near-box world at ``root`` as its ``simulation.json``
    says it was simulated, with the world's key_every and sweeps."""
    from pathlib import Path

    meta = near_box_world(root)
    if meta is None:
        raise ConfigError(f"{root}: not a world written with points='near-boxes'")
    try:
        c = dict(meta["config"])
        config = SimConfig(**{**c, "classes": tuple(c["classes"]), "lidar": LidarConfig(**c["lidar"])})
        key_every, sweeps = int(meta.get("key_every", 1)), int(meta.get("sweeps", 1))
    except (KeyError, TypeError, ValueError) as e:
        raise DataFormatError(Path(root) / "simulation.json", f"no simulator configuration to simulate again ({e})") from None
    return SimulatedSequence(config, int(meta["seed"]), sequence_id), key_every, sweeps


def _key_frame_points(seq: SimulatedSequence, key_every: int, sweeps: int, frame: int) -> np.ndarray:
    """The points of written frame ``frame``: its sweeps simulated and aggregated as :func:`write_dataset` does."""
    last = frame * key_every
    recent = [(f.points, f.ego_pose) for f in (seq.simulate(i) for i in range(max(0, last - sweeps + 1), last + 1))]
    return recent[-1][0] if sweeps == 1 else _aggregate_sweeps(recent, recent[-1][1])


class WholeSweeps:
    """A sequence of a near-box world whose frames carry their whole points, simulated again
    from the world's seed when a frame's points are read (:func:`whole_points`: the bytes the
    whole world would hold); everything else (labels, detections, poses) is the sequence's own.
    What ``sequence``, ``view`` and ``detect`` show of such a world (:func:`with_whole_sweeps`)."""

    def __init__(self, sequence, root):
        self._sequence = sequence
        # One simulator for every frame shown (building it and reading simulation.json were a
        # third of a frame's time).
        self._again = _simulated_again(root, sequence.sequence_id)

    def __getattr__(self, name: str):
        return getattr(self._sequence, name)

    def __len__(self) -> int:
        return len(self._sequence)

    def __iter__(self):
        for i in range(self._sequence.num_frames):
            yield self[i]

    def __getitem__(self, index: int):
        frame = self._sequence[index]
        return replace(frame, load_points=lambda: _key_frame_points(*self._again, frame.index))


def with_whole_sweeps(sequence, root):
    """``sequence`` of the dataset at ``root``, its frames with their whole sweeps.

    Args:
        sequence: a sequence of the dataset at ``root`` (``open_dataset(root).sequence(i)``).
        root: the dataset's folder.

    Returns:
        A :class:`WholeSweeps` where ``root`` is a near-box world (:func:`near_box_world`),
        else ``sequence`` itself.

    Example:
        >>> import tempfile
        >>> from ssda_core.data import open_dataset
        >>> root = write_dataset(tempfile.mkdtemp() + "/w", 1, SimConfig(frames=2, actors=3), points="near-boxes")
        >>> seq = open_dataset(root).sequence(0)
        >>> np.array_equal(with_whole_sweeps(seq, root)[1].points, whole_points(root, 0, 1))
        True
    """
    return WholeSweeps(sequence, root) if near_box_world(root) is not None else sequence


# What share of a frame's points lie near its boxes, at most (6.6 % measured on the default
# world, docs/simulator.md; the bound is what the free-space check asks for).
NEAR_BOX_SHARE = 0.15


def world_bytes(sequences: int, config: SimConfig, key_every: int = 1, sweeps: int = 1, points: str = "all") -> int:
    """What :func:`write_dataset` writes of sweeps, at most: each written frame holds up to
    ``sweeps`` sweeps (fewer at a sequence's start) of one return per beam and azimuth step that
    dropout keeps, 16 bytes a point (x, y, z, intensity as float32). The sweeps are nearly all
    of a world (labels, detections and poses are kilobytes); the simulated LiDAR hits the ground
    or an object with almost every ray, so this is within a few percent of what is written (a
    test).

    Example:
        >>> round(world_bytes(60, SimConfig()) / 1e9, 1)  # the standard profile's world at 10 Hz
        12.0
        >>> world_bytes(60, SimConfig(frames=200), key_every=5, sweeps=5) / world_bytes(60, SimConfig())
        1.96
    """
    lidar = config.lidar
    per_sequence = sum(min(sweeps, i + 1) for i in range(0, config.frames, key_every))
    share = NEAR_BOX_SHARE if points == "near-boxes" else 1.0
    return round(sequences * per_sequence * lidar.beams * lidar.azimuth_steps * (1 - lidar.dropout) * 16 * share)


def write_dataset(out, sequences: int, config: SimConfig = SimConfig(), seed: int = 0, overwrite: bool = False, on_frame=None,
                  key_every: int = 1, sweeps: int = 1, points: str = "all", workers: int | None = None):
    """Simulate a world and write it in the KITTI tracking layout (what ``ssda-viz simulate`` does).

    With ``key_every`` > 1 only every ``key_every``-th simulated frame is written (a key frame,
    as nuScenes annotates 2 Hz key frames of its 20 Hz LiDAR), its points the last ``sweeps``
    sweeps up to it moved into its sensor frame by the ego poses (moving objects smear, as
    nuScenes detectors see them), its labels and detections those of the key frame;
    ``dataset.json`` then states the period (``frame_period * key_every``) the readers time
    frames by.

    ``points="near-boxes"`` keeps of each written frame only the points near its label and
    detection boxes (:func:`points_near_boxes`): every crop the method takes is the same as
    from the whole sweep, in about a fifteenth of the disk. ``simulation.json`` says so; the whole
    sweeps are the seed's to simulate again (:class:`SimulatedSequence`).

    Sequences are simulated side by side, one process per core (:func:`simulation_workers`),
    where the world is big enough to pay for starting them; every frame is a function of
    (seed, sequence, frame), so the files are the same bytes with any number of workers.

    Written into ``OUT.partial-*`` beside ``out`` and renamed at the end: an interrupted run
    leaves no folder under the final name. The same seed gives byte-identical files.

    Args:
        out: the dataset folder to write.
        sequences: how many sequences (numbered from 0).
        config: what each sequence simulates.
        seed: the world's seed.
        overwrite: replace ``out`` if it is a dataset ``simulate`` wrote (never another folder).
        on_frame: called once per frame simulated (a progress bar).
        key_every: write every N-th simulated frame (1: all of them, at ``config.frame_period``).
        sweeps: sweeps aggregated into a written frame's points (1: its own).
        points: "all" (whole sweeps, a complete KITTI layout) or "near-boxes".
        workers: processes simulating sequences (1: this one alone); None: :func:`simulation_workers`.

    Returns:
        ``out`` as a Path.

    Example:
        >>> import tempfile
        >>> out = write_dataset(tempfile.mkdtemp() + "/world", 1, SimConfig(frames=2, actors=2))
        >>> sorted(p.name for p in out.iterdir())  # the marker says ssda wrote it: --overwrite may replace it
        ['.ssda-output.json', 'detections', 'simulation.json', 'splits.json', 'training']
    """
    import json
    from pathlib import Path

    out = Path(out)
    check_range("sequences", sequences, 1, MAX_SEQUENCES)
    check_range("key_every", key_every, 1, 100)
    check_range("sweeps", sweeps, 1, 100)
    check_seed(seed)
    if points not in POINT_CONTENTS:
        raise ConfigError(f"points must be one of {', '.join(POINT_CONTENTS)}, got {points!r}", field="points")
    # Before the first frame: a world of many gigabytes would otherwise stop when the disk fills.
    check_free_space(out, world_bytes(sequences, config, key_every, sweeps, points), "the simulated world")
    if workers is not None:
        check_range("workers", workers, 1, 1024)
    n_workers = simulation_workers(sequences, config.frames) if workers is None else min(workers, sequences)
    with output_folder(out, overwrite, "simulate") as tmp:
        jobs = [_SequenceJob(tmp, sid, config, seed, key_every, sweeps, points, cast_threads=2 if n_workers == 1 else 1)
                for sid in range(sequences)]
        if n_workers == 1:
            from threadpoolctl import threadpool_limits

            with threadpool_limits(1):  # as in a worker: BLAS's threads were slower on these transforms
                for job in jobs:
                    job.run(on_frame)
        else:
            _run_side_by_side(jobs, n_workers, on_frame)
        (tmp / "splits.json").write_text(json.dumps(split_ids(sequences), indent=1) + "\n")
        meta = {"generator": "ssda simulate", "seed": seed, "sequences": sequences, "frames": config.frames,
                "actors": config.actors, "classes": list(config.classes)}
        if key_every > 1 or sweeps > 1:
            meta.update(key_every=key_every, sweeps=sweeps)
        if points != "all":
            meta.update(points=f"{points} (within {NEAR_BOX_SCALE:g} half diagonals + {NEAR_BOX_PAD:g} m of each frame's "
                               "label and detection boxes; the rest is the seed's to simulate again)",
                        config=asdict(config))
        (tmp / "simulation.json").write_text(json.dumps(meta, indent=1) + "\n")
        if key_every > 1 or config.frame_period != 0.1:
            period = round(config.frame_period * key_every, 9)
            (tmp / "dataset.json").write_text(json.dumps({"frame_period_s": period}, indent=1) + "\n")
    return out


@dataclass(frozen=True)
class _SequenceJob:
    """One sequence of :func:`write_dataset`, written into the world's partial folder ``tmp``."""

    tmp: object
    sid: int
    config: SimConfig
    seed: int
    key_every: int
    sweeps: int
    points: str
    cast_threads: int = 2

    def run(self, on_frame=None) -> None:
        from ssda_core.data.kitti import (
            KittiObjects,
            format_detection_rows,
            format_object_rows,
            lidar_to_camera,
            observation_angle,
            pose_to_oxts_row,
        )

        tmp, config, key_every, sweeps, points = self.tmp, self.config, self.key_every, self.sweeps, self.points
        seq = SimulatedSequence(config, self.seed, self.sid)
        seq.simulator.cast_threads = self.cast_threads
        calib_text = Calibration.identity().to_text()
        name = seq.name
        velo = tmp / "training" / "velodyne" / name
        velo.mkdir(parents=True)
        label_rows, det_parts, oxts, recent = [], [], [], []
        for i in range(config.frames):
            f = seq.simulate(i)
            recent = (recent + [(f.points, f.ego_pose)])[-sweeps:]
            if on_frame is not None:
                on_frame()
            if i % key_every:
                continue
            k = i // key_every
            cloud = f.points if sweeps == 1 else _aggregate_sweeps(recent, f.ego_pose)
            if points == "near-boxes":
                cloud = points_near_boxes(cloud, np.concatenate([f.gt.params, f.detections.params]))
            # Through Python's file write, not ndarray.tofile: a full disk is then ENOSPC
            # (one line), where numpy's fwrite raises an OSError without an errno.
            (velo / f"{k:06d}.bin").write_bytes(cloud.tobytes())
            label_rows.append(f.gt if key_every == 1 else replace(f.gt, frames=np.full(len(f.gt), k)))
            det_parts.append(f.detections if key_every == 1 else replace(f.detections, frames=np.full(len(f.detections), k)))
            oxts.append(pose_to_oxts_row(f.ego_pose))
        gt = Boxes.concatenate(label_rows)
        cam = lidar_to_camera(gt.params, seq.calibration)
        objs = KittiObjects(gt.frames, gt.track_ids, gt.class_names, gt.truncation, gt.occlusion,
                            observation_angle(cam), gt.bbox2d, cam, np.full(len(gt), np.nan))
        counts = "".join(f"{int(n)}\n" for n in gt.num_points)  # points inside each label row's box
        for sub, text in (("label_02", format_object_rows(objs, with_score=False)), ("calib", calib_text),
                          ("oxts", "".join(oxts)), ("num_points", counts)):
            (tmp / "training" / sub).mkdir(parents=True, exist_ok=True)
            (tmp / "training" / sub / f"{name}.txt").write_text(text)
        det = Boxes.concatenate(det_parts)
        for c in config.classes:
            d = det.of_class(c)
            folder = tmp / "detections" / DETECTION_SOURCE / c
            folder.mkdir(parents=True, exist_ok=True)
            (folder / f"{name}.txt").write_text(
                format_detection_rows(d.frames, d.class_names, d.bbox2d, d.scores, lidar_to_camera(d.params, seq.calibration))
            )


# Starting a worker (a new interpreter importing open3d) costs about 2 s, what 2 cores save
# in about 200 frames; below this many frames a world is simulated in this process.
PARALLEL_MIN_FRAMES = 400


def simulation_workers(sequences: int, frames: int) -> int:
    """How many processes :func:`write_dataset` simulates ``sequences`` of ``frames`` in: one
    per core this process may use, at most one per sequence, and 1 for a world under
    :data:`PARALLEL_MIN_FRAMES` frames.

    Example:
        >>> simulation_workers(1, 10_000), simulation_workers(60, 2)
        (1, 1)
    """
    import os

    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    if sequences * frames < PARALLEL_MIN_FRAMES:
        return 1
    return max(1, min(cores, sequences))


_frame_done = None  # a worker's queue of frames done (set by _worker_start)


def _worker_start(queue) -> None:
    import signal

    from threadpoolctl import threadpool_limits

    global _frame_done
    _frame_done = queue
    # One core per worker: BLAS's own threads (the sweeps' transforms) would share it.
    threadpool_limits(1)
    # Ctrl-C reaches the whole process group: the parent stops the workers itself.
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _worker_run(job: _SequenceJob) -> None:
    job.run(lambda: _frame_done.put(1))


def _run_side_by_side(jobs: list[_SequenceJob], workers: int, on_frame) -> None:
    """Run ``jobs`` in ``workers`` new processes (spawned: open3d's threads do not survive a
    fork), ``on_frame`` called here for each frame they report. An error in a worker is raised
    here; an interrupt here stops every worker before it propagates, so nothing writes into
    the partial folder while it is removed."""
    import multiprocessing
    import queue
    import time

    ctx = multiprocessing.get_context("spawn")
    done = ctx.Queue()
    pool = ctx.Pool(workers, initializer=_worker_start, initargs=(done,))
    try:
        result = pool.map_async(_worker_run, jobs, chunksize=1)
        expected, reported, quiet_since = sum(job.config.frames for job in jobs), 0, None
        while reported < expected:
            try:
                done.get(timeout=0.1)
            except queue.Empty:
                if result.ready() and not result.successful():
                    break
                # Every job returned: its last reports are in the queue's pipe, seconds at most.
                quiet_since = quiet_since or (time.monotonic() if result.ready() else None)
                if quiet_since is not None and time.monotonic() - quiet_since > 10:
                    break
                continue
            reported += 1
            if on_frame is not None:
                on_frame()
        result.get()
        pool.close()
    except BaseException:
        pool.terminate()
        raise
    finally:
        pool.join()


def _aggregate_sweeps(recent: list[tuple[np.ndarray, np.ndarray]], pose: np.ndarray) -> np.ndarray:
    """The points (N, 4) of sweeps ``recent`` (points, world-from-sensor pose), oldest first, in
    the sensor frame of ``pose``: static points line up, moving objects smear."""
    to_key = np.linalg.inv(pose)
    parts = []
    for pts, p in recent:
        m = to_key @ p
        moved = pts.copy()
        moved[:, :3] = (pts[:, :3].astype(np.float64) @ m[:3, :3].T + m[:3, 3]).astype(np.float32)
        parts.append(moved)
    return np.concatenate(parts)
