"""Folders of raw LiDAR sweeps with no labels and no detections (issue 33)::

    ROOT/**/<folder>/0000000000.bin ...   KITTI raw Velodyne sweeps: float32 (x, y, z, reflectance)
    ROOT/**/<folder>/000000.pcd ...       or point clouds open3d reads (x, y, z; intensity 0)
    ROOT/**/sensors/lidar/<ns>.feather    or Argoverse 2 sweeps (x, y, z, intensity; ego frame),
                                          as in an AV2 sensor or LiDAR log without annotations

Every folder that holds sweeps (``velodyne_points/`` of a KITTI raw drive, ``velodyne_points/data/``
of the synced download, an AV2 log's ``sensors/lidar/``, any folder of ``.pcd`` files; a
``.feather`` file is a sweep only where its name is a timestamp, so an AV2 log's pose and
calibration tables are not) is a sequence of its own, its sweeps in
file-name order; sequences are numbered in path order and the dataset has one split, ``all``.
A KITTI raw drive's poses are read where it has them: ``DRIVE/oxts/data/<sweep name>.txt`` (or
``DRIVE/oxts/``) for every sweep of ``DRIVE/velodyne_points[/data]``, and the IMU-to-LiDAR
calibration ``calib_imu_to_velo.txt`` in the drive's folder or the one above (the date's);
without all of them a sequence has no poses.
A folder with sweeps of two formats is refused. Frames are 0.1 s apart (KITTI's
10 Hz) unless ``open_dataset(..., frame_rate=)`` says otherwise. ``ssda-viz detect`` turns such a
folder into a KITTI-layout dataset with detections, which every other command reads.
"""

from __future__ import annotations

from functools import cached_property
from pathlib import Path

import numpy as np

from ssda_core.data.base import FRAME_PERIOD_S, Frame, FrameSequence, resolve_split
from ssda_core.data.boxes import CLASSES, Boxes
from ssda_core.data.kitti import oxts_poses, read_imu_to_velo, read_raw_oxts_rows, read_velodyne
from ssda_core.data.sweeps import check_sweep_file, pcd_header
from ssda_core.errors import ConfigError, DataFormatError

__all__ = ["RawSweepsDataset", "is_raw_sweeps", "read_pcd"]

SWEEP_SUFFIXES = (".bin", ".pcd", ".feather")
_MAX_DEPTH = 4  # folders below the root searched for sweeps


def _named_as_sweep(path: Path) -> bool:
    """A sweep's name: a ``.bin`` or ``.pcd``, or a ``.feather`` named by its timestamp (an AV2
    log's pose and calibration tables are feather files too)."""
    return path.suffix in SWEEP_SUFFIXES and (path.suffix != ".feather" or path.stem.isdigit())


def _is_sweep(path: Path) -> bool:
    """A sweep file: named as one and a regular file (what else bears the name is refused when
    the folder's sweeps are listed)."""
    return _named_as_sweep(path) and path.is_file()


def read_pcd(path: str | Path) -> np.ndarray:
    """A ``.pcd`` point cloud as (N, 4) float32 (x, y, z, 0): open3d's reader.

    Args:
        path: the file.

    Returns:
        The points.

    Raises:
        DataFormatError: not a regular file, a header that disagrees with its data
            (:func:`~ssda_core.data.sweeps.pcd_header`), unreadable, or NaN / infinite coordinates.

    Example:
        >>> import tempfile, open3d as o3d
        >>> path = tempfile.mkdtemp() + "/a.pcd"
        >>> _ = o3d.io.write_point_cloud(path, o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.eye(3))))
        >>> read_pcd(path).shape
        (3, 4)
    """
    import open3d as o3d

    header = pcd_header(path)  # the header agrees with the data: open3d pads or cuts where it does not
    cloud = o3d.io.read_point_cloud(str(path), format="pcd", remove_nan_points=False, remove_infinite_points=False)
    xyz = np.asarray(cloud.points, dtype=np.float32)
    if len(xyz) != header["points"]:
        raise DataFormatError(path, f"open3d read {len(xyz)} of the {header['points']} points its header says (not a "
                              "point cloud open3d can read)")
    if not np.isfinite(xyz).all():
        raise DataFormatError(path, "point cloud has NaN or infinite values")
    return np.c_[xyz, np.zeros(len(xyz), np.float32)]


def _sweep_folders(root: Path) -> list[Path]:
    """The folders with sweeps, each once: a folder reached again through a link (a link to a
    folder above it, say) is the same folder, found first at the shallower depth."""
    found, seen = [], set()
    for depth in range(_MAX_DEPTH + 1):
        for folder in sorted(root.glob("/".join(["*"] * depth)) if depth else [root]):
            if folder.is_dir() and not folder.name.startswith(".") and any(_is_sweep(p) for p in folder.iterdir()):
                st = folder.stat()
                if (st.st_dev, st.st_ino) not in seen:
                    seen.add((st.st_dev, st.st_ino))
                    found.append(folder)
    return sorted(found)


def is_raw_sweeps(root: Path) -> bool:
    """Whether ``root`` is a folder of raw sweeps: no KITTI tracking ``training/`` folder, and
    sweep files in it or in its folders up to four levels down.

    Args:
        root: the folder.

    Returns:
        True for a raw sweep folder.

    Example:
        >>> import tempfile
        >>> root = Path(tempfile.mkdtemp()); (root / "drive" / "velodyne_points").mkdir(parents=True)
        >>> _ = (root / "drive" / "velodyne_points" / "0000000000.bin").write_bytes(np.zeros(8, np.float32).tobytes())
        >>> is_raw_sweeps(root), is_raw_sweeps(root / "drive"), is_raw_sweeps(Path(tempfile.mkdtemp()))
        (True, True, False)
    """
    return root.is_dir() and not (root / "training").is_dir() and bool(_sweep_folders(root))


class RawSweepSequence(FrameSequence):
    """One folder of sweeps: frames in file-name order, no labels, no detections; a KITTI raw
    drive's poses where it has its oxts and IMU calibration."""

    def __init__(self, folder: Path, sequence_id: int, frame_period: float):
        self.folder = folder
        self.sequence_id = sequence_id
        self.name = f"{sequence_id:04d}"
        self.frame_period = frame_period
        self.detection_sources: tuple[str, ...] = ()
        suffixes = sorted({p.suffix for p in self.files})
        if len(suffixes) > 1:
            raise DataFormatError(folder, f"mixed sweep formats ({', '.join(suffixes)}): give a folder of one format")

    @cached_property
    def files(self) -> list[Path]:
        """The sweeps in name order. Anything else named as a sweep (a FIFO, a folder, a broken
        link) is refused unread: skipping it would renumber every later frame."""
        named = sorted(p for p in self.folder.iterdir() if _named_as_sweep(p))
        for p in named:
            check_sweep_file(p)
        return named

    @property
    def num_frames(self) -> int:
        return len(self.files)

    @property
    def timestamps(self) -> np.ndarray:
        return np.arange(self.num_frames) * self.frame_period

    @property
    def has_points(self) -> bool:
        return True

    @property
    def gt(self) -> Boxes | None:
        return None

    @cached_property
    def oxts(self) -> tuple[list[Path], Path] | None:
        """A KITTI raw drive's oxts file for every sweep and its ``calib_imu_to_velo.txt``, or None."""
        folder = self.folder
        drive = folder.parent.parent if folder.name == "data" and folder.parent.name == "velodyne_points" else \
            folder.parent if folder.name == "velodyne_points" else None
        if drive is None:
            return None
        calib = next((p for p in (drive / "calib_imu_to_velo.txt", drive.parent / "calib_imu_to_velo.txt") if p.is_file()), None)
        for oxts in (drive / "oxts" / "data", drive / "oxts"):
            files = [oxts / f"{p.stem}.txt" for p in self.files]
            if calib is not None and files and all(p.is_file() for p in files):
                return files, calib
        return None

    @cached_property
    def _oxts_read(self) -> tuple[list[str], list[np.ndarray]] | None:
        return None if self.oxts is None else read_raw_oxts_rows(self.oxts[0])

    @property
    def oxts_rows(self) -> list[str] | None:
        """Each sweep's oxts row as its file has it (checked), or None without :attr:`oxts`."""
        return None if self._oxts_read is None else self._oxts_read[0]

    @cached_property
    def imu_to_velo(self) -> np.ndarray | None:
        """(4, 4) IMU -> LiDAR from the drive's ``calib_imu_to_velo.txt``, or None."""
        return None if self.oxts is None else read_imu_to_velo(self.oxts[1])

    @cached_property
    def ego_poses(self) -> np.ndarray | None:
        """(F, 4, 4) world-from-LiDAR from the drive's oxts (:attr:`oxts`), or None."""
        if self._oxts_read is None:
            return None
        return oxts_poses(self._oxts_read[1]) @ np.linalg.inv(self.imu_to_velo)

    def detections(self, source: str) -> Boxes:
        raise ConfigError(f"{self.folder}: raw sweeps have no detection source {source!r}; detect makes a dataset "
                          "with one from them (docs/detection.md)")

    def read(self, index: int) -> np.ndarray:
        """Frame ``index``'s points, (N, 4) float32."""
        path = self.files[index]
        if path.suffix == ".feather":
            from ssda_core.data.av2 import read_av2_lidar

            return read_av2_lidar(path)
        return read_velodyne(path) if path.suffix == ".bin" else read_pcd(path)

    def __getitem__(self, index: int) -> Frame:
        self._check_index(index)
        poses = self.ego_poses
        return Frame(index=index, timestamp=index * self.frame_period, load_points=lambda: self.read(index), gt=None,
                     detections={}, ego_pose=None if poses is None else poses[index])


class RawSweepsDataset:
    """A folder of raw sweep folders as a dataset of unlabelled sequences, one split ``all``.

    Example:
        >>> import tempfile
        >>> root = Path(tempfile.mkdtemp())
        >>> for drive in ("a", "b"):
        ...     (root / drive).mkdir()
        ...     for i in range(3):
        ...         _ = (root / drive / f"{i:010d}.bin").write_bytes(np.ones((5, 4), np.float32).tobytes())
        >>> ds = RawSweepsDataset(root)
        >>> ds.kind, ds.sequence_ids, ds.splits, len(ds.sequence(1)), ds.sequence(1)[2].points.shape
        ('raw', (0, 1), {'all': (0, 1)}, 3, (5, 4))
    """

    kind = "raw"
    classes: tuple[str, ...] = CLASSES

    def __init__(self, root: str | Path, frame_period: float = FRAME_PERIOD_S):
        self.root = Path(root)
        folders = _sweep_folders(self.root)
        if not folders:
            raise DataFormatError(self.root, f"no sweep files ({', '.join(SWEEP_SUFFIXES)}) in it or below it")
        self._sequences = [RawSweepSequence(f, i, frame_period) for i, f in enumerate(folders)]
        self.frame_period = frame_period
        self.sequence_ids = tuple(range(len(folders)))
        self.detection_sources: tuple[str, ...] = ()
        self.splits = {"all": self.sequence_ids}

    @property
    def name(self) -> str:
        return self.root.resolve().name

    @property
    def frame_period(self) -> float:
        """Seconds between frames (every sequence's)."""
        return self._sequences[0].frame_period

    @frame_period.setter
    def frame_period(self, seconds: float) -> None:
        for seq in self._sequences:
            seq.frame_period = seconds

    def folder_of(self, sequence_id: int) -> Path:
        """The sweep folder sequence ``sequence_id`` reads."""
        return self.sequence(sequence_id).folder

    def sequence(self, sequence_id: int | str) -> RawSweepSequence:
        try:
            return self._sequences[int(sequence_id)]
        except (ValueError, IndexError):
            raise ConfigError(f"{self.root}: no sequence {sequence_id!r}; it has {len(self._sequences)} "
                              f"(0..{len(self._sequences) - 1})") from None

    def sequences(self, split: str | None = None) -> list[RawSweepSequence]:
        return [self._sequences[i] for i in self.split_ids(split)]

    def split_ids(self, split: str | None) -> tuple[int, ...]:
        return resolve_split(split, self.splits, self.sequence_ids, str(self.root))
