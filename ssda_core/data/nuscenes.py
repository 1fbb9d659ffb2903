"""The nuScenes layout: its JSON tables, LIDAR_TOP sweeps, and detection / tracking results JSON.

::

    DATAROOT/v1.0-<version>/scene.json, sample.json, sample_data.json, sample_annotation.json,
                            instance.json, category.json, ego_pose.json, calibrated_sensor.json,
                            sensor.json, ...            the devkit's tables
    DATAROOT/samples/LIDAR_TOP/*.pcd.bin                key-frame sweeps: float32 x, y, z, intensity, ring
    DATAROOT/sweeps/LIDAR_TOP/*.pcd.bin                 the sweeps between key frames
    DATAROOT/detections/<NAME>.json                     (optional) a detector's results JSON (MEGVII,
                                                        CenterPoint...): detection source NAME

A sequence is a scene; its frames are the scene's key-frame samples (2 Hz in nuScenes), stepped
with the real time between them. Boxes and points are in the ego-vehicle frame of the key
frame's LIDAR_TOP sweep (x forward, y left, z up: the library's LiDAR frame, as for AV2).

The tables are read and indexed by the official devkit's ``NuScenes(version, dataroot)``, boxes
are the devkit's ``Box`` moved by its quaternions, and aggregated sweeps are its
``LidarPointCloud.from_file_multisweep``. The devkit pins ``numpy<2`` and ssda runs on numpy 2
(rerun needs it): set-up installs the devkit without its pins (``pip install --no-deps``) and a
test runs the devkit's own tests of these parts under ssda's interpreter. The devkit checks no
field, so ssda checks the fields it uses (a one-line error naming the table and the record), and
where the devkit cannot index the tables at all, finds the record that stops it.
"""

from __future__ import annotations

import math
from contextlib import contextmanager
from functools import cached_property
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from ssda_core.data.base import Frame, FrameSequence, resolve_split, rows_by_frame
from ssda_core.data.boxes import Boxes
from ssda_core.data.geometry import quaternion_rotation
from ssda_core.data.sweeps import check_float_sweep, read_float_sweep
from ssda_core.errors import ConfigError, DataFormatError, MissingDataError
from ssda_core.io import file_in_root, optional_input_file, read_json

# The nuScenes tracking classes (the tracking challenge's seven).
NUSCENES_CLASSES = ("car", "truck", "bus", "trailer", "motorcycle", "bicycle", "pedestrian")

# nuScenes category -> tracking class, as the devkit's ``category_to_tracking_name``; a category
# not here (barriers, cones, construction vehicles, animals...) is not a tracking class.
CATEGORY_TO_CLASS = {
    "vehicle.bicycle": "bicycle",
    "vehicle.bus.bendy": "bus",
    "vehicle.bus.rigid": "bus",
    "vehicle.car": "car",
    "vehicle.motorcycle": "motorcycle",
    "human.pedestrian.adult": "pedestrian",
    "human.pedestrian.child": "pedestrian",
    "human.pedestrian.construction_worker": "pedestrian",
    "human.pedestrian.police_officer": "pedestrian",
    "vehicle.trailer": "trailer",
    "vehicle.truck": "truck",
}

TABLES = ("category", "attribute", "visibility", "instance", "sensor", "calibrated_sensor", "ego_pose",
          "log", "scene", "sample", "sample_data", "sample_annotation", "map")
# What this reader uses; the others are the devkit's and must exist for it to open the folder.
_READ_TABLES = ("scene", "sample", "sample_data", "sample_annotation", "instance", "category",
                "ego_pose", "calibrated_sensor", "sensor")

LIDAR_CHANNEL = "LIDAR_TOP"
QUATERNION_TOLERANCE = 1e-4  # |q| - 1 beyond this is not a rotation


# ---------------------------------------------------------------- the devkit

def devkit():
    """The parts of the nuScenes devkit that the reader uses (``NuScenes``, ``Box``,
    ``LidarPointCloud``, pyquaternion's ``Quaternion``); a one-line error where it is missing."""
    try:
        from nuscenes.nuscenes import NuScenes
        from nuscenes.utils.data_classes import Box, LidarPointCloud
        from pyquaternion import Quaternion
    except ImportError as e:
        raise ConfigError(f"reading nuScenes data needs the nuScenes devkit ({e}): `make setup` installs it, or "
                          '`pip install -e ".[nuscenes]" && pip install --no-deps nuscenes-devkit==1.2.0`') from None
    return SimpleNamespace(NuScenes=NuScenes, Box=Box, LidarPointCloud=LidarPointCloud, Quaternion=Quaternion)


# ---------------------------------------------------------------- geometry of the records

@contextmanager
def reading(path: Path, what: str):
    """Any malformed field met while reading ``what`` (a record) of the file at ``path``: one
    typed error naming both (a missing key, a string where numbers go, a non-unit rotation)."""
    try:
        yield
    except KeyError as e:
        raise DataFormatError(path, f"{what}: missing field {e.args[0]!r}") from None
    except (TypeError, ValueError, AttributeError, IndexError, OverflowError) as e:  # Overflow: an integer past 64 bits
        raise DataFormatError(path, f"{what}: {e}") from None


def quaternion_matrix(q) -> np.ndarray:
    """(3, 3) rotation of a unit quaternion [w, x, y, z]; another is a ValueError (see :func:`reading`)."""
    q = np.asarray(q, dtype=np.float64).reshape(-1)
    if q.shape != (4,) or not np.all(np.isfinite(q)):
        raise ValueError("rotation must be 4 finite numbers [w, x, y, z]")
    norm = float(np.linalg.norm(q))
    if abs(norm - 1.0) > QUATERNION_TOLERANCE:
        raise ValueError(f"rotation quaternion is not unit (norm {norm:.6g})")
    return quaternion_rotation(q)


def yaw_quaternion(yaw: float) -> list[float]:
    """[w, x, y, z] of a rotation about +z."""
    return [math.cos(yaw / 2.0), 0.0, 0.0, math.sin(yaw / 2.0)]


def check_translation(translation) -> np.ndarray:
    """(3,) of a record's ``translation``; anything else is a ValueError (see :func:`reading`)."""
    t = np.asarray(translation, dtype=np.float64).reshape(-1)
    if t.shape != (3,) or not np.all(np.isfinite(t)):
        raise ValueError("translation must be 3 finite numbers")
    return t


def transform(rotation, translation) -> np.ndarray:
    """(4, 4) of a record's ``rotation`` (quaternion) and ``translation``."""
    out = np.eye(4)
    out[:3, 3] = check_translation(translation)
    out[:3, :3] = quaternion_matrix(rotation)
    return out


def records_to_boxes(records: list[dict], ego_pose: dict, path: Path, label: str = "") -> np.ndarray:
    """nuScenes box records (global ``translation``, ``size`` [w, l, h], ``rotation``) -> (N, 7)
    library boxes (x, y, z, yaw, l, w, h) in the ego frame of ``ego_pose`` (an ``ego_pose``
    record, checked): each the devkit's ``Box``, moved into the ego frame as the devkit's
    ``get_sample_data`` moves it. A malformed record is a :class:`DataFormatError` naming
    ``path`` and the record (its token, or ``label``)."""
    kit = devkit()
    shift, turn = -np.asarray(ego_pose["translation"], dtype=np.float64), kit.Quaternion(ego_pose["rotation"]).inverse
    out = np.zeros((len(records), 7))
    for k, r in enumerate(records):
        at = str(r.get("token") or label) if isinstance(r, dict) else label
        with reading(path, at):
            center = check_translation(r["translation"])
            quaternion_matrix(r["rotation"])  # the check: 4 finite numbers of a unit quaternion
            size = np.asarray(r["size"], dtype=np.float64).reshape(-1)
            if size.shape != (3,) or not np.all(np.isfinite(size)) or np.any(size <= 0):
                raise ValueError("size must be 3 positive numbers [w, l, h]")
            box = kit.Box(center, size, kit.Quaternion(np.asarray(r["rotation"], dtype=np.float64)))
        box.translate(shift)
        box.rotate(turn)
        width, length, height = box.wlh
        out[k] = (*box.center, box.orientation.yaw_pitch_roll[0], length, width, height)
    return out


def boxes_to_records(params: np.ndarray, world_from_ego: np.ndarray) -> list[dict]:
    """The inverse of :func:`records_to_boxes`: (N, 7) ego-frame boxes -> global ``translation``,
    ``size`` [w, l, h] and ``rotation`` fields."""
    out = []
    yaw0 = math.atan2(world_from_ego[1, 0], world_from_ego[0, 0])
    for x, y, z, yaw, length, width, height in np.asarray(params, dtype=np.float64).reshape(-1, 7):
        c = world_from_ego @ np.array([x, y, z, 1.0])
        out.append({"translation": [float(v) for v in c[:3]], "size": [float(width), float(length), float(height)],
                    "rotation": yaw_quaternion(float(yaw) + yaw0)})
    return out


SWEEP_LAYOUT = (5, "x, y, z, intensity, ring")  # a .pcd.bin's float32 columns


def read_lidar(path: str | Path) -> np.ndarray:
    """A ``.pcd.bin`` sweep (float32 x, y, z, intensity, ring) -> (N, 5) float32, sensor frame."""
    return read_float_sweep(path, *SWEEP_LAYOUT)


# ---------------------------------------------------------------- tables

def find_version(root: Path, version: str | None = None) -> str:
    """The table folder's name (``v1.0-mini``, ``v1.0-trainval``...): ``version`` or the only one there."""
    if version is not None:
        if not (root / version).is_dir():
            raise MissingDataError(root / version, "nuScenes table folder not found")
        return version
    found = sorted(p.name for p in root.glob("v1.0-*") if p.is_dir())
    if not found:
        raise MissingDataError(root, "not a nuScenes dataset (no v1.0-* table folder)")
    if len(found) > 1:
        raise ConfigError(f"{root}: several nuScenes versions ({', '.join(found)}); name one")
    return found[0]


def is_nuscenes(root: Path) -> bool:
    return any(p.is_dir() and (p / "scene.json").is_file() for p in Path(root).glob("v1.0-*"))


class NuScenesTables:
    """The devkit's ``NuScenes`` of one version (``.nusc``: its tables, indexed by token), and
    what the reader takes from it, checked."""

    def __init__(self, root: Path, version: str):
        self.root = root
        self.version = version
        folder = root / version
        for name in TABLES:
            if not (folder / f"{name}.json").is_file():
                raise MissingDataError(folder / f"{name}.json", "nuScenes table not found")
        kit = devkit()
        try:
            self.nusc = kit.NuScenes(version=version, dataroot=str(root), verbose=False)
        except Exception as e:  # the devkit indexes the tables without checking them: say where
            check_tables(root, version)
            raise DataFormatError(folder, f"the nuScenes devkit cannot index the tables: {type(e).__name__}: {e}") from None
        for name in _READ_TABLES:
            _check_records(self.path(name), getattr(self.nusc, name))
        self.anns_of_sample: dict[str, list[dict]] = {
            s["token"]: [self.nusc.get("sample_annotation", t) for t in s["anns"]] for s in self.nusc.sample
        }
        # The devkit's index of each sample's key-frame sweeps by channel.
        self.lidar_of_sample: dict[str, dict] = {}
        for sample in self.nusc.sample:
            token = sample["data"].get(LIDAR_CHANNEL)
            if token is not None:
                sd = self.nusc.get("sample_data", token)
                if not isinstance(sd.get("filename"), str):
                    raise DataFormatError(self.path("sample_data"), f"{token}: filename must be a string")
                self.lidar_of_sample[sample["token"]] = sd

    def path(self, table: str) -> Path:
        return self.root / self.version / f"{table}.json"

    def get(self, table: str, token, referrer: str) -> dict:
        try:
            return self.nusc.get(table, token)
        except (KeyError, TypeError):
            raise DataFormatError(self.path(table), f"no record {token!r} (referred to by {referrer})") from None

    def category_name(self, annotation: dict) -> str:
        name = annotation.get("category_name")  # the devkit's, from the annotation's instance
        if not isinstance(name, str):
            raise DataFormatError(self.path("category"), f"the category of sample_annotation {annotation['token']}: name must be a string")
        return name


def _check_records(path: Path, rows) -> list[dict]:
    """``rows`` if it is a table: a list of records, each with a string ``token`` of its own (the
    devkit's index would keep only the last of two records with one token)."""
    if not isinstance(rows, list):
        raise DataFormatError(path, "expected a list of records, each with a string 'token'")
    seen: dict[str, int] = {}
    for k, r in enumerate(rows):
        if not isinstance(r, dict) or not isinstance(r.get("token"), str):
            raise DataFormatError(path, f"record {k}: expected an object with a string 'token'")
        first = seen.setdefault(r["token"], k)
        if first != k:
            raise DataFormatError(path, f"record {k}: token {r['token']} is also record {first}'s (tokens must be unique)")
    return rows


def check_tables(root: Path, version: str) -> None:
    """Find the record that stopped the devkit indexing the tables (it reads the fields below
    without checking them): a :class:`DataFormatError` naming its table and token."""
    folder = root / version
    rows: dict[str, list[dict]] = {}
    index: dict[str, dict[str, dict]] = {}
    for name in TABLES:
        path = folder / f"{name}.json"
        rows[name] = _check_records(path, read_json(path))
        index[name] = {r["token"]: r for r in rows[name]}

    def follow(table: str, rec: dict, field: str, target: str) -> dict:
        value = rec.get(field)
        if not isinstance(value, str) or value not in index[target]:
            raise DataFormatError(folder / f"{table}.json", f"{rec['token']}: {field} {value!r} names no {target} record")
        return index[target][value]

    for ann in rows["sample_annotation"]:
        inst = follow("sample_annotation", ann, "instance_token", "instance")
        category = follow("instance", inst, "category_token", "category")
        if "name" not in category:
            raise DataFormatError(folder / "category.json", f"{category['token']}: missing field 'name'")
        follow("sample_annotation", ann, "sample_token", "sample")
    for sd in rows["sample_data"]:
        sensor = follow("calibrated_sensor", follow("sample_data", sd, "calibrated_sensor_token", "calibrated_sensor"),
                        "sensor_token", "sensor")
        for field in ("modality", "channel"):
            if not isinstance(sensor.get(field), str):
                raise DataFormatError(folder / "sensor.json", f"{sensor['token']}: {field} must be a string")
        if "is_key_frame" not in sd:
            raise DataFormatError(folder / "sample_data.json", f"{sd['token']}: missing field 'is_key_frame'")
        if sd["is_key_frame"]:
            follow("sample_data", sd, "sample_token", "sample")
    maps = rows["map"]
    if not maps or not all(isinstance(m.get("log_tokens"), list) for m in maps):
        raise DataFormatError(folder / "map.json", "every map record needs its 'log_tokens' (a list)")
    for m in maps:
        if not file_in_root(root, m.get("filename"), folder / "map.json", m["token"]).exists():  # the devkit asserts it exists
            raise DataFormatError(folder / "map.json", f"{m['token']}: filename {m.get('filename')!r} is not a map mask under {root}")
    logged = {t for m in maps for t in m["log_tokens"] if isinstance(t, str)}
    for log in rows["log"]:
        if log["token"] not in logged:
            raise DataFormatError(folder / "log.json", f"{log['token']}: no map record lists this log")


# ---------------------------------------------------------------- sequences

class NuScenesScene(FrameSequence):
    """One scene as a :class:`~ssda_core.data.base.Sequence` of its key frames."""

    _unit = "scene"

    def __init__(self, dataset: NuScenesDataset, sequence_id: int, scene: dict):
        self.dataset = dataset
        self.tables = dataset.tables
        self.sequence_id = sequence_id
        self.scene = scene
        self.name = str(scene.get("name") or scene["token"])
        self._det_cache: dict[str, Boxes] = {}

    @cached_property
    def samples(self) -> list[dict]:
        """The scene's samples in time order (following ``next`` from ``first_sample_token``)."""
        t = self.tables
        out, token, seen = [], self.scene.get("first_sample_token"), set()
        if not token:
            raise DataFormatError(t.path("scene"), f"{self.scene['token']}: scene {self.name} has no first_sample_token")
        while token:
            if not isinstance(token, str):
                raise DataFormatError(t.path("sample"), f"scene {self.name}: sample token {token!r} is not a string")
            if token in seen:
                raise DataFormatError(t.root / t.version / "sample.json", f"sample {token!r}: 'next' links loop")
            seen.add(token)
            rec = t.get("sample", token, f"scene {self.scene['token']}")
            out.append(rec)
            token = rec.get("next")
        return out

    @property
    def sample_tokens(self) -> list[str]:
        return [s["token"] for s in self.samples]

    @property
    def num_frames(self) -> int:
        return len(self.samples)

    @cached_property
    def timestamps(self) -> np.ndarray:
        """(F,) seconds from the scene's first key frame (sample timestamps are microseconds)."""
        with reading(self.tables.path("sample"), f"a sample of scene {self.name}"):
            us = np.array([int(s["timestamp"]) for s in self.samples], dtype=np.int64)
        return (us - us[0]) * 1e-6 if len(us) else np.zeros(0)

    def _lidar(self, i: int) -> dict | None:
        return self.tables.lidar_of_sample.get(self.samples[i]["token"])

    @cached_property
    def _poses(self) -> list[tuple[np.ndarray, np.ndarray] | None]:
        """Per key frame: (world-from-ego, ego-from-sensor) of its LIDAR_TOP sweep, or None."""
        return [None if (sd := self._lidar(i)) is None else self._sweep_pose(sd) for i in range(self.num_frames)]

    def _sweep_pose(self, sd: dict) -> tuple[np.ndarray, np.ndarray]:
        """(world-from-ego, ego-from-sensor) of the sample_data record ``sd``."""
        t = self.tables
        ego = t.get("ego_pose", sd.get("ego_pose_token"), f"sample_data {sd['token']}")
        cal = t.get("calibrated_sensor", sd.get("calibrated_sensor_token"), f"sample_data {sd['token']}")
        with reading(t.path("ego_pose"), str(ego["token"])):
            world_from_ego = transform(ego["rotation"], ego["translation"])
        with reading(t.path("calibrated_sensor"), str(cal["token"])):
            ego_from_sensor = transform(cal["rotation"], cal["translation"])
        return world_from_ego, ego_from_sensor

    @property
    def ego_poses(self) -> np.ndarray:
        """(F, 4, 4) world-from-ego of each key frame; NaN where a frame has no LIDAR_TOP sweep."""
        return np.stack([p[0] if p is not None else np.full((4, 4), np.nan) for p in self._poses]) if self._poses else np.zeros((0, 4, 4))

    def _ego_pose(self, i: int) -> dict:
        """The ``ego_pose`` record of key frame ``i``'s LIDAR_TOP sweep (checked)."""
        if self._poses[i] is None:
            raise MissingDataError(self.tables.root, f"sample {self.samples[i]['token']}: no {LIDAR_CHANNEL} key frame")
        sd = self._lidar(i)
        return self.tables.get("ego_pose", sd["ego_pose_token"], f"sample_data {sd['token']}")

    @cached_property
    def gt(self) -> Boxes:
        """Every annotation of the scene's key frames, ego frame; class: the tracking class, or
        the nuScenes category where it has none (kept apart: neither tracked nor scored)."""
        t = self.tables
        params, names, tids, frames, npts = [], [], [], [], []
        instance_ids: dict[str, int] = {}
        for i, sample in enumerate(self.samples):
            anns = t.anns_of_sample.get(sample["token"], [])
            if not anns:
                continue
            params.append(records_to_boxes(anns, self._ego_pose(i), t.path("sample_annotation")))
            for a in anns:
                category = t.category_name(a)
                names.append(CATEGORY_TO_CLASS.get(category, category))
                tids.append(instance_ids.setdefault(a["instance_token"], len(instance_ids)))
                frames.append(i)
                with reading(t.path("sample_annotation"), str(a["token"])):
                    npts.append(int(np.int64(a.get("num_lidar_pts", -1))))  # past 64 bits: one line, not a crash
        if not params:
            return Boxes.empty()
        return Boxes(np.concatenate(params), np.array(names), track_ids=np.array(tids), frames=np.array(frames),
                     num_points=np.array(npts))

    @property
    def has_points(self) -> bool:
        return any(self._lidar(i) is not None for i in range(self.num_frames))

    @cached_property
    def detection_sources(self) -> tuple[str, ...]:
        """The dataset's detection sources that hold this scene: a results JSON written for some
        scenes (``detect --split``) is no source of the others, whose frames still open."""
        return tuple(s for s in self.dataset.detection_sources
                     if any(t in self.dataset.detection_results(s) for t in self.sample_tokens))

    def detections(self, source: str) -> Boxes:
        """A detection results JSON's boxes of this scene's key frames, ego frame; only the
        tracking classes (a detector's barriers and cones are not read)."""
        if source not in self._det_cache:
            results = self.dataset.detection_results(source)
            path = self.dataset.detection_path(source)
            if not any(t in results for t in self.sample_tokens):
                raise DataFormatError(path, f"holds no sample of scene {self.name}: it was written for other scenes "
                                            "(detect on a split of them); detect this scene too")
            params, names, scores, frames = [], [], [], []
            for i, token in enumerate(self.sample_tokens):
                if token not in results:
                    raise DataFormatError(path, f"results has no entry for sample {token!r} (scene {self.name})")
                recs = [r for r in results[token] if r.get("detection_name") in NUSCENES_CLASSES]
                if not recs:
                    continue
                params.append(records_to_boxes(recs, self._ego_pose(i), path, f"a box of sample {token}"))
                names += [r["detection_name"] for r in recs]
                scores += [_score(r, path, token) for r in recs]
                frames += [i] * len(recs)
            self._det_cache[source] = (
                Boxes(np.concatenate(params), np.array(names), scores=np.array(scores), frames=np.array(frames))
                if params else Boxes.empty()
            )
        return self._det_cache[source]

    @cached_property
    def _frame_rows(self) -> dict[str, list[np.ndarray]]:
        tables = {"__gt__": self.gt} | {s: self.detections(s) for s in self.detection_sources}
        return {key: rows_by_frame(boxes.frames, self.num_frames) for key, boxes in tables.items()}

    def points(self, i: int) -> np.ndarray | None:
        """(N, 4) float32 x, y, z, intensity of key frame ``i``, ego frame: its LIDAR_TOP sweep,
        or with the dataset's ``sweeps`` > 1 that many sweeps back from it (the sweeps between
        key frames included), each moved through its own ego pose into the key frame's ego frame,
        points within ``min_distance`` of a sweep's sensor (in x and in y) dropped: the aggregation nuScenes
        detectors are fed (the devkit's ``LidarPointCloud.from_file_multisweep``; a test)."""
        return None if self._lidar(i) is None else self.sweep_points(i)[0]

    def sweep_points(self, i: int, sweeps: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(points (N, 4) as :meth:`points`, time_lag (N,) seconds before the key frame): the
        devkit's ``from_file_multisweep`` into the key frame's sensor frame, then through the
        sensor's calibration into its ego frame. The sweeps' records are checked first; where the
        devkit cannot read a file, or reads NaN, the file is named."""
        t = self.tables
        n = max(1, sweeps if sweeps is not None else self.dataset.sweeps)
        key = self._lidar(i)
        if key is None:
            raise MissingDataError(t.root, f"sample {self.samples[i]['token']}: no {LIDAR_CHANNEL} key frame")
        files = self._check_sweeps(key, n)
        kit = devkit()
        try:
            cloud, lags = kit.LidarPointCloud.from_file_multisweep(
                t.nusc, self.samples[i], LIDAR_CHANNEL, LIDAR_CHANNEL, nsweeps=n, min_distance=self.dataset.min_distance)
        except (OSError, ValueError):  # a file missing or cut short: found below
            cloud = None
        if cloud is None or not np.all(np.isfinite(cloud.points)):
            for path in files:  # the devkit checks no file: name the one at fault
                read_lidar(path)
            raise DataFormatError(t.path("sample_data"), f"{key['token']}: the devkit could not aggregate its sweeps")
        ego_from_sensor = self._poses[i][1]
        pts = np.empty((cloud.nbr_points(), 4), np.float32)
        pts[:, :3] = cloud.points[:3].T.astype(np.float64) @ ego_from_sensor[:3, :3].T + ego_from_sensor[:3, 3]
        pts[:, 3] = cloud.points[3]
        return pts, lags[0]

    def _check_sweeps(self, key: dict, n: int) -> list[Path]:
        """The files of the ``n`` sweeps back from the key frame's (fewer where the scene starts),
        their records checked (poses, timestamps, file names, links): what the devkit reads unchecked."""
        t = self.tables
        sd, files = key, []
        for _ in range(n):
            self._sweep_pose(sd)
            with reading(t.path("sample_data"), sd["token"]):
                if not isinstance(sd.get("timestamp"), int) or isinstance(sd["timestamp"], bool):
                    raise ValueError("timestamp must be an integer (microseconds)")
                if not isinstance(sd.get("filename"), str) or not sd["filename"].endswith(".bin"):
                    raise ValueError("filename must be the path of a .bin sweep")
            # Resolved inside the dataset root and stat-checked before the devkit opens it: a
            # table never makes ssda read elsewhere, and a FIFO never blocks the read.
            files.append(check_float_sweep(file_in_root(t.root, sd["filename"], t.path("sample_data"), sd["token"]),
                                           *SWEEP_LAYOUT))
            prev = sd.get("prev")
            if not isinstance(prev, str):
                raise DataFormatError(t.path("sample_data"), f"{sd['token']}: prev must be a token ('' for a scene's first sweep)")
            if not prev:
                break
            sd = t.get("sample_data", prev, f"sample_data {sd['token']}")
        return files

    def __getitem__(self, index: int) -> Frame:
        self._check_index(index)
        rows = self._frame_rows
        pose = self._poses[index]
        return Frame(
            index=index,
            timestamp=float(self.timestamps[index]),
            load_points=lambda: self.points(index),
            gt=self.gt.select(rows["__gt__"][index]),
            detections={s: self.detections(s).select(rows[s][index]) for s in self.detection_sources},
            ego_pose=None if pose is None else pose[0],
        )


def _score(record: dict, path: Path, token: str) -> float:
    value = record.get("detection_score")
    if not isinstance(value, (int, float)) or not math.isfinite(value):
        raise DataFormatError(path, f"sample {token!r}: detection_score must be a finite number, got {value!r}")
    return float(value)


class NuScenesDataset:
    """A nuScenes dataset folder (any version: mini, trainval, test, or one that ``simulate
    --format nuscenes`` wrote). Sequence ids are the scenes' places in ``scene.json``; a scene can
    also be named (``scene-0103``)."""

    kind = "nuscenes"
    classes: tuple[str, ...] = NUSCENES_CLASSES

    def __init__(self, root: str | Path, version: str | None = None, sweeps: int = 1, min_distance: float = 1.0):
        """``sweeps``: LIDAR_TOP sweeps a frame's points aggregate (1: the key frame's alone;
        nuScenes detectors take 10); ``min_distance``: points closer than this to a sweep's sensor
        in both x and y (the ego car's own roof) are dropped, as the devkit does (1 m)."""
        if sweeps < 1:
            raise ConfigError(f"sweeps must be at least 1, got {sweeps}")
        self.root = Path(root)
        self.sweeps, self.min_distance = sweeps, min_distance
        self.version = find_version(self.root, version)
        self.tables = NuScenesTables(self.root, self.version)
        self.scenes = self.tables.nusc.scene
        for sc in self.scenes:
            if not isinstance(sc.get("name"), str):
                raise DataFormatError(self.tables.path("scene"), f"{sc['token']}: the scene's name must be a string")
        self.scene_index = {sc["name"]: i for i, sc in enumerate(self.scenes)}
        self.sequence_ids: tuple[int, ...] = tuple(range(len(self.scenes)))
        det_root = self.root / "detections"
        self.detection_sources: tuple[str, ...] = (
            tuple(sorted(p.stem for p in det_root.glob("*.json"))) if det_root.is_dir() else ()
        )
        self._sequences: dict[int, NuScenesScene] = {}
        self._results: dict[str, dict[str, list[dict]]] = {}

    @property
    def name(self) -> str:
        return self.root.resolve().name

    def detection_path(self, source: str) -> Path:
        return self.root / "detections" / f"{source}.json"

    def detection_results(self, source: str) -> dict[str, list[dict]]:
        if source not in self.detection_sources:
            raise ConfigError(f"{self.root}: no detection source {source!r}; available: {', '.join(self.detection_sources) or 'none'}")
        if source not in self._results:
            self._results[source] = read_results(self.detection_path(source))["results"]
        return self._results[source]

    def sequence(self, sequence_id: int | str) -> NuScenesScene:
        text = str(sequence_id).strip()
        names = self.scene_index
        if text in names:
            sid = names[text]
        elif text.isdigit() and int(text) in self.sequence_ids:
            sid = int(text)
        else:
            known = ", ".join(s.get("name", "?") for s in self.scenes[:6]) + (" ..." if len(self.scenes) > 6 else "")
            raise ConfigError(f"{self.root}: no scene {sequence_id!r}; it has {len(self.scenes)} scenes (0..{len(self.scenes) - 1}: {known})")
        if sid not in self._sequences:
            self._sequences[sid] = NuScenesScene(self, sid, self.scenes[sid])
        return self._sequences[sid]

    def sequences(self, split: str | None = None) -> list[NuScenesScene]:
        return [self.sequence(i) for i in self.split_ids(split)]

    @cached_property
    def splits(self) -> dict[str, tuple[int, ...]]:
        """``all``, and the splits of ``DATAROOT/splits.json`` ({name: [scene names]}), which
        ``simulate --format nuscenes`` writes (train / val / test, and the devkit's mini_train /
        mini_val that its scenes are named after)."""
        splits: dict[str, tuple[int, ...]] = {}
        path = optional_input_file(self.root / "splits.json", "splits file")
        if path is not None:
            data = read_json(path)
            names = self.scene_index
            if not isinstance(data, dict):
                raise DataFormatError(path, "expected an object of split name -> list of scene names")
            for split, members in data.items():
                if not isinstance(members, list) or not all(isinstance(m, str) for m in members):
                    raise DataFormatError(path, f"split {split!r} must be a list of scene names")
                unknown = [m for m in members if m not in names]
                if unknown:
                    raise DataFormatError(path, f"split {split!r} names scenes not in the dataset: {unknown[:3]}")
                splits[split] = tuple(names[m] for m in members)
        splits["all"] = self.sequence_ids
        return splits

    def split_ids(self, split: str | None) -> tuple[int, ...]:
        return resolve_split(split, self.splits, self.sequence_ids, str(self.root))


# ---------------------------------------------------------------- results JSON

def read_results(path: str | Path) -> dict:
    """A nuScenes detection or tracking results JSON, checked: ``{"meta": {...}, "results":
    {sample token: [box records]}}``."""
    path = Path(path)
    data = read_json(path, "results file not found")
    if not isinstance(data, dict) or not isinstance(data.get("results"), dict):
        raise DataFormatError(path, "expected an object with 'results': {sample_token: [boxes]} (and 'meta')")
    for token, boxes in data["results"].items():
        if not isinstance(boxes, list) or not all(isinstance(b, dict) for b in boxes):
            raise DataFormatError(path, f"results[{token!r}] must be a list of box objects")
    return data


RESULTS_META = {"use_camera": False, "use_lidar": True, "use_radar": False, "use_map": False, "use_external": False}


def tracking_results(scenes: list[NuScenesScene], tracks: dict[str, Boxes]) -> dict:
    """A nuScenes tracking results object of ``tracks`` (scene name -> tracked Boxes with
    frames, track ids, scores, class names, ego frame) over every key frame of ``scenes``
    (a key frame with no track gets an empty list, as the evaluator wants). ``velocity``: each
    track's global x, y velocity by differences of its centres over the key frames' timestamps
    (central where it has both neighbours; 0 for a one-box track)."""
    results: dict[str, list[dict]] = {}
    for scene in scenes:
        boxes = tracks.get(scene.name, Boxes.empty())
        boxes = boxes.select(np.isin(boxes.class_names, NUSCENES_CLASSES))
        recs: list[dict | None] = [None] * len(boxes)
        for i in np.unique(boxes.frames):
            rows = np.nonzero(boxes.frames == i)[0]
            pose = scene._poses[int(i)]
            if pose is None:
                continue
            for k, r in zip(rows, boxes_to_records(boxes.params[rows], pose[0])):
                recs[k] = r
        velocity = _track_velocities(boxes, recs, scene.timestamps)
        for i, token in enumerate(scene.sample_tokens):
            results[token] = [
                {"sample_token": token, "translation": recs[k]["translation"], "size": recs[k]["size"],
                 "rotation": recs[k]["rotation"], "velocity": velocity[k], "tracking_id": str(int(boxes.track_ids[k])),
                 "tracking_name": str(boxes.class_names[k]),
                 "tracking_score": float(boxes.scores[k]) if np.isfinite(boxes.scores[k]) else 0.0}
                for k in np.nonzero(boxes.frames == i)[0] if recs[k] is not None
            ]
    return {"meta": RESULTS_META, "results": results}


# The geometric detector's classes (ssda_core.detection.CLASS_PRIORS) as nuScenes detection names.
DETECTION_NAMES = {"Car": "car", "Pedestrian": "pedestrian", "Cyclist": "bicycle"}


def detection_results(scenes: list[NuScenesScene], detections: dict[str, Boxes], made_by: str | None = None) -> dict:
    """A nuScenes detection results object of ``detections`` (scene name -> Boxes with frames,
    scores, class names, ego frame) over every key frame of ``scenes`` (an empty list where a
    key frame has none). Classes are named by :data:`DETECTION_NAMES` (a nuScenes name is
    kept); ``velocity`` is 0 (single-frame boxes), ``attribute_name`` empty. ``made_by`` goes
    into ``meta`` (what a later run may replace)."""
    results: dict[str, list[dict]] = {}
    for scene in scenes:
        boxes = detections.get(scene.name, Boxes.empty())
        names = np.array([DETECTION_NAMES.get(str(c), str(c)) for c in boxes.class_names])
        poses = scene.ego_poses
        for i, token in enumerate(scene.sample_tokens):
            rows = np.nonzero((boxes.frames == i) & np.isin(names, NUSCENES_CLASSES))[0]
            if not len(rows) or np.isnan(poses[i]).any():
                results[token] = []
                continue
            results[token] = [{"sample_token": token, **rec, "velocity": [0.0, 0.0], "detection_name": str(names[k]),
                               "detection_score": float(boxes.scores[k]), "attribute_name": ""}
                              for k, rec in zip(rows, boxes_to_records(boxes.params[rows], poses[i]))]
    return {"meta": {**RESULTS_META, **({"made_by": made_by} if made_by else {})}, "results": results}


def _track_velocities(boxes: Boxes, recs: list[dict | None], timestamps: np.ndarray) -> list[list[float]]:
    out = [[0.0, 0.0] for _ in range(len(boxes))]
    for tid in np.unique(boxes.track_ids):
        rows = [k for k in np.nonzero(boxes.track_ids == tid)[0] if recs[k] is not None]
        rows.sort(key=lambda k: boxes.frames[k])
        if len(rows) < 2:
            continue
        t = timestamps[boxes.frames[rows]]
        xy = np.array([recs[k]["translation"][:2] for k in rows])
        v = np.gradient(xy, t, axis=0)
        for k, vk in zip(rows, v):
            out[k] = [float(vk[0]), float(vk[1])]
    return out
