"""The Argoverse 2 sensor-log sample layout (one log)::

    ROOT/annotations.feather            cuboids: timestamp_ns, track_uuid, category, length_m, width_m,
                                        height_m, qw, qx, qy, qz, tx_m, ty_m, tz_m, num_interior_pts
    ROOT/sensors/lidar/<timestamp>.feather   sweeps: x, y, z, intensity, ... (ego frame)
    ROOT/city_SE3_egovehicle.feather    ego poses

Boxes are in the ego-vehicle frame (x forward, y left, z up), which is the library's LiDAR frame.
AV2 categories map to the library's classes by :data:`AV2_CLASS_MAP` (others keep their AV2 name).
"""

from __future__ import annotations

from functools import cached_property
from pathlib import Path

import numpy as np

from ssda_core.data.base import Frame, FrameSequence, resolve_split, rows_by_frame
from ssda_core.data.boxes import Boxes
from ssda_core.data.geometry import quaternion_rotation
from ssda_core.errors import DataFormatError
from ssda_core.io import check_input_file

AV2_CLASS_MAP = {
    "REGULAR_VEHICLE": "Car",
    "PEDESTRIAN": "Pedestrian",
    "BICYCLIST": "Cyclist",
    "MOTORCYCLIST": "Cyclist",
}

_ANNOTATION_COLUMNS = (
    "timestamp_ns", "track_uuid", "category", "length_m", "width_m", "height_m",
    "qw", "qx", "qy", "qz", "tx_m", "ty_m", "tz_m", "num_interior_pts",
)


def _read_feather(path: Path, columns: tuple[str, ...]):
    from pyarrow import feather

    check_input_file(path, "feather file")
    try:
        table = feather.read_table(path)
    except Exception as e:  # pyarrow raises several types for a damaged file
        raise DataFormatError(path, f"unreadable feather file ({type(e).__name__})") from None
    missing = [c for c in columns if c not in table.column_names]
    if missing:
        raise DataFormatError(path, f"missing columns: {', '.join(missing)}")
    return table


def _numbers(table, path: Path, name: str, integer: bool = False) -> np.ndarray:
    """Column ``name`` as float64 (int64 with ``integer``); a column of another type or with a
    missing value is a typed error naming the file, the column and the row."""
    import pyarrow.types as pat

    col = table.column(name)
    ok = pat.is_integer(col.type) or (not integer and pat.is_floating(col.type))
    if not ok:
        raise DataFormatError(path, f"column {name}: {col.type} values, expected {'integers' if integer else 'numbers'}")
    values = col.to_numpy(zero_copy_only=False)
    if col.null_count:
        raise DataFormatError(path, f"column {name}, row {_first_null(col)}: missing value")
    return values.astype(np.int64 if integer else np.float64)


def _strings(table, path: Path, name: str) -> np.ndarray:
    import pyarrow.types as pat

    col = table.column(name)
    if not (pat.is_string(col.type) or pat.is_large_string(col.type)):
        raise DataFormatError(path, f"column {name}: {col.type} values, expected strings")
    if col.null_count:
        raise DataFormatError(path, f"column {name}, row {_first_null(col)}: missing value")
    return col.to_numpy(zero_copy_only=False).astype(str)


def _first_null(col) -> int:
    return int(np.nonzero(np.asarray(col.is_null().to_numpy(zero_copy_only=False)))[0][0])


def quaternion_yaw(qw, qx, qy, qz) -> np.ndarray:
    """Heading about +z of rotations given as quaternions (w, x, y, z), of any length: scaled by
    their largest component first, so that a file's unnormalised or huge values give the same
    heading as the unit quaternion and never overflow (NaN where a quaternion is all zeros).

    Example:
        >>> import numpy as np
        >>> np.degrees(quaternion_yaw(np.array([1.0, 2.0, 1e300]), 0.0, 0.0, np.array([1.0, 2.0, 1e300])))
        array([90., 90., 90.])
    """
    q = np.stack(np.broadcast_arrays(*(np.asarray(v, dtype=np.float64) for v in (qw, qx, qy, qz))))
    with np.errstate(invalid="ignore", divide="ignore"):
        w, x, y, z = q / np.abs(q).max(0)
    # The homogeneous form (w^2 + x^2 - y^2 - z^2 where a unit quaternion has 1 - 2 (y^2 + z^2)):
    # the same for a unit quaternion, and independent of its length.
    return np.arctan2(2.0 * (w * z + x * y), w * w + x * x - y * y - z * z)


def read_av2_lidar(path: str | Path) -> np.ndarray:
    """An AV2 sweep -> (N, 4) float32 (x, y, z, intensity), ego frame."""
    path = Path(path)
    table = _read_feather(path, ("x", "y", "z", "intensity"))
    pts = np.stack([_numbers(table, path, c) for c in ("x", "y", "z", "intensity")], 1).reshape(-1, 4).astype(np.float32)
    if not np.all(np.isfinite(pts)):
        raise DataFormatError(path, "point cloud has NaN or infinite values")
    return pts


class Av2Sequence(FrameSequence):
    """The single log of the sample as a :class:`~ssda_core.data.base.Sequence`."""

    def __init__(self, root: Path):
        self.root = root
        self.name = "0000"
        self.sequence_id = 0
        path = root / "annotations.feather"
        table = _read_feather(path, _ANNOTATION_COLUMNS)
        col = {c: _numbers(table, path, c, integer=True) for c in ("timestamp_ns", "num_interior_pts")}
        col.update({c: _strings(table, path, c) for c in ("track_uuid", "category")})
        numeric = np.stack([_numbers(table, path, c) for c in _ANNOTATION_COLUMNS[3:13]], 1).reshape(-1, 10)
        if not np.all(np.isfinite(numeric)):
            raise DataFormatError(path, f"row {int(np.nonzero(~np.isfinite(numeric).all(1))[0][0])}: NaN or infinite value")
        sizes = numeric[:, :3]
        if not np.all(np.any(numeric[:, 3:7] != 0, 1)):
            raise DataFormatError(path, f"row {int(np.nonzero(~np.any(numeric[:, 3:7] != 0, 1))[0][0])}: "
                                  "quaternion (0, 0, 0, 0) is no rotation")
        if np.any(sizes <= 0):
            raise DataFormatError(path, f"row {int(np.nonzero((sizes <= 0).any(1))[0][0])}: non-positive cuboid size")
        self.timestamps_ns = np.unique(col["timestamp_ns"].astype(np.int64))
        frames = np.searchsorted(self.timestamps_ns, col["timestamp_ns"].astype(np.int64))
        uuids, track_ids = np.unique(col["track_uuid"].astype(str), return_inverse=True)
        self.track_uuids = uuids
        yaw = quaternion_yaw(*(numeric[:, i] for i in range(3, 7)))
        params = np.c_[numeric[:, 7:10], yaw, sizes]
        self.categories = col["category"].astype(str)
        self.gt = Boxes(
            params,
            np.array([AV2_CLASS_MAP.get(c, c) for c in self.categories]),
            track_ids=track_ids,
            frames=frames,
            num_points=col["num_interior_pts"].astype(np.int64),
        )
        self._rows = rows_by_frame(frames, len(self.timestamps_ns))

    @property
    def num_frames(self) -> int:
        return len(self.timestamps_ns)

    @property
    def timestamps(self) -> np.ndarray:
        """(F,) seconds from the first sweep."""
        return (self.timestamps_ns - self.timestamps_ns[0]) * 1e-9

    @cached_property
    def lidar_files(self) -> dict[int, Path]:
        folder = self.root / "sensors" / "lidar"
        files = {}
        if folder.is_dir():
            index = {int(t): i for i, t in enumerate(self.timestamps_ns)}
            for p in folder.glob("*.feather"):
                if p.stem.isdigit() and int(p.stem) in index:
                    files[index[int(p.stem)]] = p
        return files

    @property
    def has_points(self) -> bool:
        return bool(self.lidar_files)

    @property
    def detection_sources(self) -> tuple[str, ...]:
        return ()

    def detections(self, source: str) -> Boxes:
        from ssda_core.errors import ConfigError

        raise ConfigError(f"{self.root}: the AV2 sample has no detection source {source!r} (ground truth only)")

    @cached_property
    def ego_poses(self) -> np.ndarray | None:
        path = self.root / "city_SE3_egovehicle.feather"
        if not path.is_file():
            return None
        cols = ("timestamp_ns", "qw", "qx", "qy", "qz", "tx_m", "ty_m", "tz_m")
        table = _read_feather(path, cols)
        ts = _numbers(table, path, "timestamp_ns", integer=True)
        q = np.stack([_numbers(table, path, c) for c in cols[1:5]], 1).reshape(-1, 4)
        t = np.stack([_numbers(table, path, c) for c in cols[5:]], 1).reshape(-1, 3)
        lookup = {int(v): i for i, v in enumerate(ts)}
        poses = np.full((self.num_frames, 4, 4), np.nan)
        for f, stamp in enumerate(self.timestamps_ns):
            i = lookup.get(int(stamp))
            if i is not None:
                poses[f] = _pose(q[i], t[i])
        return poses

    def __getitem__(self, index: int) -> Frame:
        self._check_index(index)
        rows = self._rows[index]
        path = self.lidar_files.get(index)
        poses = self.ego_poses
        return Frame(
            index=index,
            timestamp=(self.timestamps_ns[index] - self.timestamps_ns[0]) * 1e-9,
            load_points=(lambda: read_av2_lidar(path)) if path is not None else (lambda: None),
            gt=self.gt.select(rows),
            detections={},
            ego_pose=None if poses is None or np.isnan(poses[index]).any() else poses[index],
        )


def _pose(q: np.ndarray, t: np.ndarray) -> np.ndarray:
    """World-from-ego (4, 4) of a quaternion (w, x, y, z) and a translation; all NaN (no pose)
    where the quaternion has no direction or a value is not finite."""
    norm = float(np.linalg.norm(q))
    if not (np.isfinite(norm) and norm > 0 and np.all(np.isfinite(t))):
        return np.full((4, 4), np.nan)
    out = np.eye(4)
    out[:3, :3] = quaternion_rotation(q)
    out[:3, 3] = t
    return out


class Av2Dataset:
    """The AV2 sample as a one-sequence dataset (sequence id 0)."""

    kind = "av2"
    # The class set the categories map into (AV2_CLASS_MAP); a cuboid of any other category keeps
    # its AV2 name, is neither tracked nor scored, and is counted apart by ``info``.
    classes: tuple[str, ...] = tuple(dict.fromkeys(AV2_CLASS_MAP.values()))

    def __init__(self, root: str | Path):
        self.root = Path(root)
        self._sequence = Av2Sequence(self.root)
        self.sequence_ids = (0,)
        self.detection_sources: tuple[str, ...] = ()
        self.splits = {"all": (0,)}

    @property
    def name(self) -> str:
        return self.root.resolve().name

    def sequence(self, sequence_id: int | str) -> Av2Sequence:
        if str(sequence_id) not in ("0", "0000"):
            from ssda_core.errors import ConfigError

            raise ConfigError(f"{self.root}: no sequence {sequence_id!r}; the AV2 sample has one sequence, 0")
        return self._sequence

    def sequences(self, split: str | None = None) -> list[Av2Sequence]:
        return [self.sequence(i) for i in self.split_ids(split)]

    def split_ids(self, split: str | None) -> tuple[int, ...]:
        return resolve_split(split, self.splits, self.sequence_ids, str(self.root))
