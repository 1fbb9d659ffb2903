"""One ``Dataset`` / ``Sequence`` / ``Frame`` interface over every data source.

Frames load lazily: a sequence keeps its (small) label and detection tables in memory and
reads a frame's point cloud only when that frame's ``points`` is asked for.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np

from ssda_core.data.base import (  # noqa: F401 (Sequence: public here too)
    FRAME_PERIOD_RANGE_S,
    FRAME_PERIOD_S,
    Dataset,
    Frame,
    FrameSequence,
    Sequence,
    is_frame_period,
    resolve_split,
    rows_by_frame,
)
from ssda_core.data.boxes import CLASSES, Boxes
from ssda_core.data.kitti import (
    Calibration,
    KittiObjects,
    camera_to_lidar,
    kitti_image_size,
    read_calibration,
    read_detections,
    read_objects,
    read_oxts_poses,
    read_velodyne,
)
from ssda_core.errors import ConfigError, DataFormatError, MissingDataError
from ssda_core.io import optional_input_file, read_json, read_text


def _no_points() -> None:
    return None


class KittiSequence(FrameSequence):
    """One sequence of a KITTI tracking layout (see :class:`KittiTrackingDataset`)."""

    def __init__(self, root: Path, sequence_id: int, detection_sources: tuple[str, ...], frame_period: float = FRAME_PERIOD_S,
                 classes: tuple[str, ...] = CLASSES):
        self.root = root
        self.frame_period = frame_period
        self.classes = classes
        self.sequence_id = sequence_id
        self.name = f"{sequence_id:04d}"
        self._sources = detection_sources
        self._det_cache: dict[str, Boxes] = {}

    @property
    def detection_sources(self) -> tuple[str, ...]:
        return self._sources

    @cached_property
    def calibration(self) -> Calibration:
        return read_calibration(self.root / "training" / "calib" / f"{self.name}.txt")

    @property
    def label_path(self) -> Path:
        return self.root / "training" / "label_02" / f"{self.name}.txt"

    @property
    def velodyne_dir(self) -> Path:
        return self.root / "training" / "velodyne" / self.name

    @cached_property
    def labels(self) -> KittiObjects | None:
        """The raw camera-frame label rows (DontCare included), or None without a label file."""
        return read_objects(self.label_path, with_score=False) if self.label_path.is_file() else None

    @cached_property
    def gt(self) -> Boxes | None:
        lab = self.labels
        if lab is None:
            return None
        keep = lab.types != "DontCare"
        lab = lab.select(keep)
        num_points = self._num_points(len(lab))
        return Boxes(
            camera_to_lidar(lab.cam_boxes, self.calibration),
            lab.types,
            track_ids=lab.track_ids,
            frames=lab.frames,
            bbox2d=lab.bbox2d,
            truncation=lab.truncation,
            occlusion=lab.occlusion,
            num_points=num_points,
        )

    def _num_points(self, n_rows: int) -> np.ndarray | None:
        """Optional ``training/num_points/SSSS.txt`` (the simulator writes it): the number of
        points inside each non-DontCare label row's box, one integer a line."""
        path = self.root / "training" / "num_points" / f"{self.name}.txt"
        if not path.is_file():
            return None
        lines = [ln for ln in read_text(path).splitlines() if ln.strip()]
        if len(lines) != n_rows:
            raise DataFormatError(path, f"{len(lines)} counts for {n_rows} label rows")
        try:
            return np.array([int(v) for v in lines], np.int64)
        except ValueError:
            raise DataFormatError(path, "counts must be integers") from None

    @cached_property
    def _dontcare(self) -> tuple[np.ndarray, np.ndarray]:
        lab = self.labels
        if lab is None:
            return np.zeros(0, dtype=np.int64), np.zeros((0, 4))
        dc = lab.types == "DontCare"
        return lab.frames[dc], lab.bbox2d[dc]

    @cached_property
    def _velodyne_files(self) -> list[Path]:
        return sorted(self.velodyne_dir.glob("*.bin")) if self.velodyne_dir.is_dir() else []

    @property
    def has_points(self) -> bool:
        return bool(self._velodyne_files)

    @cached_property
    def ego_poses(self) -> np.ndarray | None:
        """(F, 4, 4) world-from-LiDAR from oxts, or None."""
        path = self.root / "training" / "oxts" / f"{self.name}.txt"
        if not path.is_file():
            return None
        imu_poses = read_oxts_poses(path)
        velo_to_imu = np.linalg.inv(self.calibration.Tr_imu_to_velo)
        return imu_poses @ velo_to_imu

    @cached_property
    def num_frames(self) -> int:
        n = len(self._velodyne_files)
        if self.gt is not None and len(self.labels):
            n = max(n, int(self.labels.frames.max()) + 1)
        if self.ego_poses is not None:
            n = max(n, len(self.ego_poses))
        for source in self._sources:
            d = self.detections(source)
            if len(d):
                n = max(n, int(d.frames.max()) + 1)
        return n

    @property
    def image_size(self) -> tuple[int, int]:
        return kitti_image_size(self.sequence_id)

    @property
    def timestamps(self) -> np.ndarray:
        """(F,) seconds from the sequence start (KITTI records at 10 Hz; a folder's dataset.json
        may state another period)."""
        return np.arange(self.num_frames) * self.frame_period

    def detections(self, source: str) -> Boxes:
        """All detections of ``source`` in this sequence, LiDAR frame: the folders of the
        dataset's classes (:attr:`KittiTrackingDataset.classes`); another folder (in KITTI
        tracking itself, a class outside its three) is not read
        (:meth:`KittiTrackingDataset.other_class_folders` lists them)."""
        if source not in self._det_cache:
            if source not in self._sources:
                raise ConfigError(
                    f"{self.root}: no detection source {source!r}; available: {', '.join(self._sources) or 'none'}"
                )
            parts = []
            folder = self.root / "detections" / source
            for class_dir in sorted(p for p in folder.iterdir() if p.is_dir() and p.name in self.classes):
                path = class_dir / f"{self.name}.txt"
                if not path.is_file():
                    continue
                det = read_detections(path, expected_class=class_dir.name)
                parts.append(
                    Boxes(
                        camera_to_lidar(det.cam_boxes, self.calibration),
                        det.class_names,
                        scores=det.scores,
                        frames=det.frames,
                        bbox2d=det.bbox2d,
                    )
                )
            self._det_cache[source] = Boxes.concatenate(parts)
        return self._det_cache[source]

    @cached_property
    def _frame_index(self) -> dict[str, list[np.ndarray]]:
        """Row indices per frame of the GT and each detection table (computed once, O(N))."""
        tables = {"__gt__": self.gt} | {s: self.detections(s) for s in self._sources}
        return {key: rows_by_frame(boxes.frames, self.num_frames) for key, boxes in tables.items() if boxes is not None}

    def __getitem__(self, index: int) -> Frame:
        self._check_index(index)
        idx = self._frame_index
        gt = self.gt.select(idx["__gt__"][index]) if self.gt is not None else None
        dets = {s: self.detections(s).select(idx[s][index]) for s in self._sources}
        dc_frames, dc_boxes = self._dontcare
        files = self._velodyne_files
        path = self.velodyne_dir / f"{index:06d}.bin"
        load = (lambda: read_velodyne(path)) if files else _no_points
        return Frame(
            index=index,
            timestamp=index * self.frame_period,
            load_points=load,
            gt=gt,
            detections=dets,
            ego_pose=None if self.ego_poses is None or index >= len(self.ego_poses) else self.ego_poses[index],
            dontcare=dc_boxes[dc_frames == index],
        )


def _declared_frame_period(root: Path) -> float:
    """``DATASET/dataset.json``'s ``frame_period_s`` (seconds between frames), else KITTI's 0.1."""
    path = optional_input_file(root / "dataset.json", "dataset description")
    if path is None:
        return FRAME_PERIOD_S
    data = read_json(path, "dataset description not found")
    period = data.get("frame_period_s") if isinstance(data, dict) else None
    if not is_frame_period(period):
        low, high = FRAME_PERIOD_RANGE_S
        raise DataFormatError(path, f"frame_period_s must be a number of seconds in [{low:g}, {high:g}), got {period!r}")
    return float(period)


# The validation split of the AB3DMOT benchmark (its seqmap.val); the other training sequences form `train`.
KITTI_VAL = (1, 6, 8, 10, 12, 13, 14, 15, 16, 18, 19)
KITTI_TRACKING_SEQUENCES = 21  # KITTI tracking's training sequences 0000-0020
KITTI_SOT_TEST = (19, 20)


class KittiTrackingDataset:
    """A folder in the KITTI tracking layout::

        DATASET/training/label_02/SSSS.txt
        DATASET/training/calib/SSSS.txt
        DATASET/training/velodyne/SSSS/FFFFFF.bin   (optional)
        DATASET/training/oxts/SSSS.txt              (optional)
        DATASET/detections/<NAME>/<Class>/SSSS.txt  (optional, 15 columns)
        DATASET/splits.json                         (optional: {"name": [ids...]})
        DATASET/seqmap.val                          (optional: the val split)
        DATASET/dataset.json                        (optional: {"frame_period_s": 0.5})

    Frames are 0.1 s apart (KITTI's 10 Hz) unless ``dataset.json`` states the period (the
    simulator's 2 Hz key-frame worlds write it).

    Splits: ``all``; those of ``splits.json`` and ``seqmap.val`` (val, and train the rest); and
    for KITTI tracking itself (sequences 0000-0020 exactly) its own val / train (AB3DMOT's) and
    sot-test, which no other folder in the layout gets.

    Classes (``classes``: what is tracked, trained on and scored): KITTI tracking itself has
    its three (Car, Pedestrian, Cyclist); any other folder the class folders its detection
    sources have (a nuScenes detector's output: Car, Truck, Bus, ...; KITTI's three first, the
    rest by name), or KITTI's three where it has none. Other label types (KITTI's Van, Truck,
    Tram, Misc, Person_sitting) stay in the labels as the evaluation's ignored or neighbouring
    classes and are counted apart by ``info``.
    """

    kind = "kitti"

    def __init__(self, root: str | Path):
        self.root = Path(root)
        training = self.root / "training"
        if not training.is_dir():
            raise MissingDataError(training, "not a KITTI tracking dataset (no training/ folder)")
        ids = set()
        for sub in ("label_02", "calib", "velodyne", "oxts"):
            folder = training / sub
            if folder.is_dir():
                for p in folder.iterdir():
                    # A sequence is a file SSSS.txt (a folder SSSS of sweeps under velodyne/):
                    # a folder named 0099.txt, or a file named 0099, is no sequence.
                    kind_fits = p.is_dir() if sub == "velodyne" else (p.is_file() and p.suffix == ".txt")
                    if p.stem.isdigit() and kind_fits:
                        ids.add(int(p.stem))
        self.sequence_ids: tuple[int, ...] = tuple(sorted(ids))
        det_root = self.root / "detections"
        self.detection_sources: tuple[str, ...] = (
            tuple(sorted(p.name for p in det_root.iterdir() if p.is_dir())) if det_root.is_dir() else ()
        )
        self._sequences: dict[int, KittiSequence] = {}
        self.frame_period = _declared_frame_period(self.root)
        self.classes: tuple[str, ...] = self._classes_from_data()

    def _classes_from_data(self) -> tuple[str, ...]:
        if self.sequence_ids == tuple(range(KITTI_TRACKING_SEQUENCES)) or not self.detection_sources:
            return CLASSES
        folders = {p.name for source in self.detection_sources for p in (self.root / "detections" / source).iterdir()
                   if p.is_dir() and not p.name.startswith(".")}
        return tuple(c for c in CLASSES if c in folders) + tuple(sorted(folders - set(CLASSES))) or CLASSES

    def other_class_folders(self) -> dict[str, list[str]]:
        """Per detection source, its class folders outside the dataset's classes (not read)."""
        out = {}
        for source in self.detection_sources:
            others = sorted(p.name for p in (self.root / "detections" / source).iterdir()
                            if p.is_dir() and p.name not in self.classes and not p.name.startswith("."))
            if others:
                out[source] = others
        return out

    @property
    def name(self) -> str:
        return self.root.resolve().name

    def sequence(self, sequence_id: int | str) -> KittiSequence:
        text = str(sequence_id).strip()
        if not text.isdigit():  # "abc", "1.5", "scene-0003": a KITTI sequence id is a number
            raise ConfigError(f"{self.root}: no sequence {sequence_id!r} (KITTI sequence ids are numbers); "
                              f"it has {_format_ids(self.sequence_ids)}")
        sid = int(text)
        if sid not in self.sequence_ids:
            raise ConfigError(f"{self.root}: no sequence {sequence_id!r}; it has {_format_ids(self.sequence_ids)}")
        if sid not in self._sequences:
            self._sequences[sid] = KittiSequence(self.root, sid, self.detection_sources, self.frame_period, self.classes)
        return self._sequences[sid]

    def sequences(self, split: str | None = None) -> list[KittiSequence]:
        return [self.sequence(i) for i in self.split_ids(split)]

    @cached_property
    def splits(self) -> dict[str, tuple[int, ...]]:
        splits: dict[str, tuple[int, ...]] = {}
        seqmap = self.root / "seqmap.val"
        # KITTI's own splits only for KITTI tracking itself (its 21 training sequences): another
        # folder in the layout (a detector's output over 150 nuScenes scenes, say) would get 11
        # of its scenes as "val" by their numbers (issue 32). It names its splits itself.
        kitti_tracking = self.sequence_ids == tuple(range(KITTI_TRACKING_SEQUENCES))
        val = _read_seqmap(seqmap) if optional_input_file(seqmap, "seqmap") else (KITTI_VAL if kitti_tracking else None)
        if val is not None and all(i in self.sequence_ids for i in val):
            splits["val"] = tuple(val)
            splits["train"] = tuple(i for i in self.sequence_ids if i not in val)
        if kitti_tracking:
            splits["sot-test"] = KITTI_SOT_TEST
        path = optional_input_file(self.root / "splits.json", "splits file")
        if path is not None:
            data = read_json(path)
            if not isinstance(data, dict):
                raise DataFormatError(path, "expected an object of split name -> list of sequence ids")
            for name, ids in data.items():
                if not isinstance(ids, list) or not all(isinstance(i, int) for i in ids):
                    raise DataFormatError(path, f"split {name!r} must be a list of integer sequence ids")
                unknown = [i for i in ids if i not in self.sequence_ids]
                if unknown:
                    raise DataFormatError(path, f"split {name!r} names sequences not in the dataset: {unknown}")
                splits[name] = tuple(ids)
        splits["all"] = self.sequence_ids
        return splits

    def split_ids(self, split: str | None) -> tuple[int, ...]:
        """Sequence ids of a named split, a comma list of ids (``"19,20"``), or all (None)."""
        return resolve_split(split, self.splits, self.sequence_ids, str(self.root))


def _read_seqmap(path: Path) -> tuple[int, ...]:
    ids = []
    for lineno, line in enumerate(read_text(path).splitlines(), 1):
        if not line.strip():
            continue
        head = line.split()[0]
        if not head.isdigit():
            raise DataFormatError(path, f"expected a sequence id, got {head!r}", lineno)
        ids.append(int(head))
    return tuple(ids)


def _format_ids(ids: tuple[int, ...]) -> str:
    if not ids:
        return "no sequences"
    return ", ".join(str(i) for i in ids)


@dataclass(frozen=True)
class DatasetReader:
    """One dataset layout ssda reads: ``name`` (the dataset's ``kind``), ``recognises(root)``
    says whether a folder is in it, ``open(root, sweeps)`` opens one (a :class:`Dataset`);
    ``multi_sweep``: whether its frames can aggregate several LiDAR sweeps."""

    name: str
    recognises: Callable[[Path], bool]
    open: Callable[[Path, int], Dataset]
    multi_sweep: bool = False


READERS: list[DatasetReader] = []  # tried in order; the first that recognises a folder opens it


def register_reader(reader: DatasetReader, first: bool = False) -> DatasetReader:
    """Add a dataset layout that :func:`open_dataset` tries.

    Args:
        reader: the layout (its ``name`` must be new).
        first: tried before the built-in layouts (the KITTI fallback recognises every folder, so a
            reader added last is never reached unless ``first``).

    Returns:
        ``reader``, so that it can be kept at module level.

    Raises:
        ValueError: a reader of that name is registered already.

    Example:
        >>> register_reader(READERS[0])
        Traceback (most recent call last):
        ...
        ValueError: a dataset reader named 'nuscenes' is registered already
    """
    if any(r.name == reader.name for r in READERS):
        raise ValueError(f"a dataset reader named {reader.name!r} is registered already")
    READERS.insert(0 if first else len(READERS), reader)
    return reader


def _open_nuscenes(root: Path, sweeps: int):
    from ssda_core.data.nuscenes import NuScenesDataset

    return NuScenesDataset(root, sweeps=sweeps)


def _is_nuscenes(root: Path) -> bool:
    from ssda_core.data.nuscenes import is_nuscenes

    return is_nuscenes(root)


def _open_av2(root: Path, sweeps: int):
    from ssda_core.data.av2 import Av2Dataset

    return Av2Dataset(root)


register_reader(DatasetReader("nuscenes", _is_nuscenes, _open_nuscenes, multi_sweep=True))
register_reader(DatasetReader("av2", lambda root: (root / "annotations.feather").is_file(), _open_av2))


def _is_raw(root: Path) -> bool:
    from ssda_core.data.raw import is_raw_sweeps

    return is_raw_sweeps(root)


def _open_raw(root: Path, sweeps: int):
    from ssda_core.data.raw import RawSweepsDataset

    return RawSweepsDataset(root)


register_reader(DatasetReader("raw", _is_raw, _open_raw))
# The KITTI tracking layout, also what `simulate` writes: the fallback, which says what it misses.
register_reader(DatasetReader("kitti", lambda root: True, lambda root, sweeps: KittiTrackingDataset(root)))


def open_dataset(path: str | Path, sweeps: int = 1, frame_rate: float | None = None):
    """Open a dataset folder with the first of :data:`READERS` that recognises it: nuScenes, the
    Argoverse 2 sample layout, a folder of raw sweeps (:mod:`ssda_core.data.raw`), else the
    KITTI tracking layout (what ``simulate`` writes).

    Args:
        path: the dataset's folder.
        sweeps: LiDAR sweeps a frame's points aggregate (nuScenes only: its key frame's sweep and
            the ones before it, as nuScenes detectors take 10; a KITTI or AV2 frame is one sweep).
        frame_rate: frames a second of a KITTI-layout folder, over its ``dataset.json`` (and
            KITTI's 10), or of a raw sweep folder (default 10); nuScenes and AV2 time their
            frames by their own timestamps.

    Returns:
        A :class:`~ssda_core.data.base.Dataset`.

    Raises:
        MissingDataError: the folder does not exist.
        ConfigError: ``sweeps`` other than 1 for a one-sweep layout; a frame rate for a layout
            with timestamps, or one that is not a positive number.

    Example:
        >>> import tempfile
        >>> from ssda_core.sim import SimConfig, write_dataset
        >>> root = write_dataset(tempfile.mkdtemp() + "/world", 2, SimConfig(frames=3, actors=2))
        >>> dataset = open_dataset(root)
        >>> dataset.kind, dataset.sequence_ids, dataset.detection_sources
        ('kitti', (0, 1), ('simulated',))
        >>> [r.name for r in READERS]
        ['nuscenes', 'av2', 'raw', 'kitti']
    """
    path = Path(path)
    if not path.exists():
        raise MissingDataError(path, "dataset folder not found")
    reader = next(r for r in READERS if r.recognises(path))
    if sweeps != 1 and not reader.multi_sweep:
        raise ConfigError(f"sweeps {sweeps}: {path} is not a nuScenes dataset, and its frames are one sweep each", field="sweeps")
    dataset = reader.open(path, sweeps)
    if frame_rate is not None:
        if dataset.kind not in ("kitti", "raw"):
            raise ConfigError(f"frame_rate: {path} is a {dataset.kind} dataset, which times its frames by its own timestamps",
                              field="frame_rate")
        if isinstance(frame_rate, bool) or not float(frame_rate) > 0 or not is_frame_period(1.0 / float(frame_rate)):
            low, high = FRAME_PERIOD_RANGE_S
            raise ConfigError(f"frame_rate must be in (1/{high:g}, {1 / low:g}] frames a second (frame periods of "
                              f"{low * 1000:g} ms to {high:g} s, what dataset.json may state), got {frame_rate!r}",
                              field="frame_rate")
        # Before any sequence is opened: each takes the dataset's period when it is made.
        dataset.frame_period, dataset.frame_rate_given = 1.0 / float(frame_rate), float(frame_rate)
    return dataset
