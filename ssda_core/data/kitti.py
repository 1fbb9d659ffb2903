"""KITTI tracking layout: calibration, labels, detections, results files, LiDAR <-> camera boxes.

Camera boxes (KITTI rectified camera frame: x right, y down, z forward) are rows of
``(x, y, z, ry, h, w, l)`` with (x, y, z) the *bottom* centre and ``ry`` the yaw about camera y.
LiDAR boxes follow :mod:`ssda_core.data.geometry`. The heading maps as ``yaw = -ry - pi/2``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ssda_core.data.geometry import wrap_angle
from ssda_core.data.sweeps import read_float_sweep
from ssda_core.errors import DataFormatError, MissingDataError
from ssda_core.io import MAX_TEXT_BYTES, check_input_file, read_text

# Type codes of the 15-column detection files.
DETECTION_TYPE_CODES = {1: "Pedestrian", 2: "Car", 3: "Cyclist"}
DETECTION_CODE_OF = {v: k for k, v in DETECTION_TYPE_CODES.items()}

_CALIB_ALIASES = {
    "R_rect": "R0_rect",
    "Tr_velo_cam": "Tr_velo_to_cam",
    "Tr_imu_velo": "Tr_imu_to_velo",
}


@dataclass(frozen=True)
class Calibration:
    """One sequence's calibration. Matrices are float64.

    P2: (3, 4) left colour camera projection (rectified).
    R0_rect: (3, 3) rectifying rotation.
    Tr_velo_to_cam: (4, 4) LiDAR -> reference camera.
    Tr_imu_to_velo: (4, 4) IMU -> LiDAR (identity where the file has none).
    """

    P2: np.ndarray
    R0_rect: np.ndarray
    Tr_velo_to_cam: np.ndarray
    Tr_imu_to_velo: np.ndarray

    @property
    def velo_to_rect(self) -> np.ndarray:
        """(4, 4) LiDAR -> rectified camera."""
        r0 = np.eye(4)
        r0[:3, :3] = self.R0_rect
        return r0 @ self.Tr_velo_to_cam

    @property
    def rect_to_velo(self) -> np.ndarray:
        return np.linalg.inv(self.velo_to_rect)

    @staticmethod
    def identity() -> Calibration:
        """A calibration whose camera frame is the LiDAR frame's axes permuted (for synthetic data)."""
        tr = np.eye(4)
        tr[:3, :3] = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
        p2 = np.array([[721.5377, 0.0, 609.5593, 0.0], [0.0, 721.5377, 172.854, 0.0], [0.0, 0.0, 1.0, 0.0]])
        return Calibration(p2, np.eye(3), tr, np.eye(4))

    def to_text(self) -> str:
        def row(name: str, m: np.ndarray) -> str:
            return name + ": " + " ".join(f"{v:.12e}" for v in np.asarray(m).reshape(-1)) + "\n"

        p = self.P2
        return (
            row("P0", p) + row("P1", p) + row("P2", p) + row("P3", p) + row("R0_rect", self.R0_rect)
            + row("Tr_velo_to_cam", self.Tr_velo_to_cam[:3]) + row("Tr_imu_to_velo", self.Tr_imu_to_velo[:3])
        )


def _homogeneous(m: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :4] = m
    return out


ROTATION_TOLERANCE = 1e-3
# A sequence's frame count follows from the frame indices in its files: a bound keeps one bad
# number from sizing memory (a frame 1e9 made `track` grow past 23 GB). 100,000 frames is
# nearly three hours at 10 Hz; KITTI's longest sequence has 1,059.
MAX_FRAMES = 100_000
MAX_TRACK_ID = 2**53  # every id below is an exact float64 and far inside int64


def check_rotation(rot: np.ndarray, path: Path, what: str, lineno: int | None = None) -> None:
    """Refuse a (3, 3) ``rot`` that is not a rotation (orthonormal, determinant +1, within
    :data:`ROTATION_TOLERANCE`): calibrations get inverted and chained into poses, where a
    singular, scaled or mirrored one gives a LinAlgError or silently wrong boxes. Real files
    are orthonormal to ~1e-7."""
    off = float(np.abs(rot @ rot.T - np.eye(3)).max())
    det = float(np.linalg.det(rot))
    if off > ROTATION_TOLERANCE or det <= 0:
        raise DataFormatError(path, f"{what} is not a rotation (R R^T is off the identity by {off:.3g}, det {det:.3g}; "
                                    f"tolerance {ROTATION_TOLERANCE})", lineno)


def read_calibration(path: str | Path) -> Calibration:
    """Read a KITTI tracking calibration file (both ``R0_rect:`` and ``R_rect`` spellings)."""
    path = Path(path)
    if not path.is_file():
        raise MissingDataError(path, "calibration file not found")
    rows: dict[str, np.ndarray] = {}
    lines: dict[str, int] = {}
    for lineno, line in enumerate(read_text(path).splitlines(), 1):
        parts = line.split()
        if not parts:
            continue
        key = parts[0].rstrip(":")
        key = _CALIB_ALIASES.get(key, key)
        try:
            values = np.array([float(v) for v in parts[1:]])
        except ValueError:
            raise DataFormatError(path, f"calibration row {key!r} has a non-numeric value", lineno) from None
        if not np.all(np.isfinite(values)):
            raise DataFormatError(path, f"calibration row {key!r} has NaN or infinite values", lineno)
        expected = 9 if key == "R0_rect" else 12
        if key in ("P0", "P1", "P2", "P3", "R0_rect", "Tr_velo_to_cam", "Tr_imu_to_velo") and len(values) != expected:
            raise DataFormatError(path, f"calibration row {key!r} has {len(values)} values, expected {expected}", lineno)
        rows[key] = values
        lines[key] = lineno
    for key in ("P2", "R0_rect", "Tr_velo_to_cam"):
        if key not in rows:
            raise DataFormatError(path, f"calibration has no {key} row")
    for key, rot in (("R0_rect", rows["R0_rect"].reshape(3, 3)), ("Tr_velo_to_cam", rows["Tr_velo_to_cam"].reshape(3, 4)[:, :3])):
        check_rotation(rot, path, f"calibration row {key!r}", lines[key])
    if "Tr_imu_to_velo" in rows:
        check_rotation(rows["Tr_imu_to_velo"].reshape(3, 4)[:, :3], path, "calibration row 'Tr_imu_to_velo'",
                       lines["Tr_imu_to_velo"])
    imu = _homogeneous(rows["Tr_imu_to_velo"].reshape(3, 4)) if "Tr_imu_to_velo" in rows else np.eye(4)
    return Calibration(
        rows["P2"].reshape(3, 4), rows["R0_rect"].reshape(3, 3), _homogeneous(rows["Tr_velo_to_cam"].reshape(3, 4)), imu
    )


def camera_to_lidar(cam_boxes: np.ndarray, calib: Calibration) -> np.ndarray:
    """KITTI camera boxes (N, 7) ``(x, y, z, ry, h, w, l)`` (bottom centre) -> LiDAR boxes (N, 7)."""
    cam = np.asarray(cam_boxes, dtype=np.float64).reshape(-1, 7)
    h, w, l = cam[:, 4], cam[:, 5], cam[:, 6]
    centre = cam[:, :3].copy()
    centre[:, 1] -= h / 2.0  # camera y points down: the centre is above the bottom
    velo = (np.c_[centre, np.ones(len(cam))] @ calib.rect_to_velo.T)[:, :3]
    yaw = wrap_angle(-cam[:, 3] - np.pi / 2.0)
    return np.c_[velo, yaw, l, w, h]


def lidar_to_camera(boxes: np.ndarray, calib: Calibration) -> np.ndarray:
    """LiDAR boxes (N, 7) -> KITTI camera boxes (N, 7) ``(x, y, z, ry, h, w, l)`` (bottom centre)."""
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    rect = (np.c_[b[:, :3], np.ones(len(b))] @ calib.velo_to_rect.T)[:, :3]
    rect[:, 1] += b[:, 6] / 2.0
    ry = wrap_angle(-b[:, 3] - np.pi / 2.0)
    return np.c_[rect, ry, b[:, 6], b[:, 5], b[:, 4]]


def camera_to_pseudo_lidar(cam_boxes: np.ndarray) -> np.ndarray:
    """Camera boxes -> the same boxes in a frame that is the camera's axes permuted
    (x' = z, y' = -x, z' = -y). A rigid map, so IoU computed there is the camera-frame IoU exactly;
    the evaluator uses it where no calibration is involved."""
    cam = np.asarray(cam_boxes, dtype=np.float64).reshape(-1, 7)
    h = cam[:, 4]
    return np.c_[cam[:, 2], -cam[:, 0], -cam[:, 1] + h / 2.0, wrap_angle(-cam[:, 3] - np.pi / 2.0), cam[:, 6], cam[:, 5], h]


def observation_angle(cam_boxes: np.ndarray) -> np.ndarray:
    """KITTI alpha = ry - atan2(x, z) from camera boxes, wrapped to [-pi, pi)."""
    cam = np.asarray(cam_boxes, dtype=np.float64).reshape(-1, 7)
    return wrap_angle(cam[:, 3] - np.arctan2(cam[:, 0], cam[:, 2]))


def project_to_image(boxes: np.ndarray, calib: Calibration, image_size: tuple[int, int]) -> np.ndarray:
    """2D boxes (N, 4) ``(x1, y1, x2, y2)``: the P2 projection of LiDAR boxes' corners, clipped to
    ``image_size = (width, height)``. Boxes with a corner behind the camera are clipped at z = 0.1."""
    from ssda_core.data.geometry import box_corners

    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    if len(b) == 0:
        return np.zeros((0, 4))
    corners = box_corners(b).reshape(-1, 3)
    rect = (np.c_[corners, np.ones(len(corners))] @ calib.velo_to_rect.T)
    rect[:, 2] = np.maximum(rect[:, 2], 0.1)
    uvw = rect @ calib.P2.T
    uv = (uvw[:, :2] / uvw[:, 2:3]).reshape(-1, 8, 2)
    width, height = image_size
    x1 = np.clip(uv[..., 0].min(1), 0, width - 1)
    x2 = np.clip(uv[..., 0].max(1), 0, width - 1)
    y1 = np.clip(uv[..., 1].min(1), 0, height - 1)
    y2 = np.clip(uv[..., 1].max(1), 0, height - 1)
    return np.c_[x1, y1, x2, y2]


# Image sizes of the KITTI tracking training sequences (image_02).
def kitti_image_size(sequence_id: int) -> tuple[int, int]:
    if sequence_id <= 13:
        return (1242, 375)
    if sequence_id <= 17:
        return (1224, 370)
    if sequence_id <= 19:
        return (1238, 374)
    return (1241, 376)


@dataclass(frozen=True)
class KittiObjects:
    """Rows of a KITTI label or results file, camera frame, as columns.

    frames (N,) int64; track_ids (N,) int64; types (N,) str as written; truncation (N,) float;
    occlusion (N,) int64; alpha (N,); bbox2d (N, 4); cam_boxes (N, 7) ``(x, y, z, ry, h, w, l)``;
    scores (N,) (NaN for label files).
    """

    frames: np.ndarray
    track_ids: np.ndarray
    types: np.ndarray
    truncation: np.ndarray
    occlusion: np.ndarray
    alpha: np.ndarray
    bbox2d: np.ndarray
    cam_boxes: np.ndarray
    scores: np.ndarray

    def __len__(self) -> int:
        return len(self.frames)

    def select(self, index) -> KittiObjects:
        return KittiObjects(*(getattr(self, f)[index] for f in self.__dataclass_fields__))


def _parse_floats(path: Path, lineno: int, fields: list[str]) -> np.ndarray:
    try:
        values = np.array([float(v) for v in fields])
    except ValueError:
        bad = next(v for v in fields if not _is_float(v))
        raise DataFormatError(path, f"non-numeric value {bad!r}", lineno) from None
    if not np.all(np.isfinite(values)):
        raise DataFormatError(path, "NaN or infinite value", lineno)
    return values


def _is_float(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def read_objects(path: str | Path, with_score: bool | None = None) -> KittiObjects:
    """Read a KITTI tracking label file (17 columns) or results file (18 columns).

    ``with_score`` None accepts both; True requires 18 columns; False (a label file) requires
    17 and one object per track id and frame. DontCare rows are kept (their sizes are -1). Any
    other row needs finite values and positive h, w, l; frames below :data:`MAX_FRAMES`.
    """
    path = Path(path)
    if not path.is_file():
        raise MissingDataError(path, "file not found")
    labels = with_score is False
    fast = _fast_objects(path, labels, {17, 18} if with_score is None else ({18} if with_score else {17}),
                         results=with_score is True)
    if fast is not None:
        return fast
    # Slow path: find and name the first bad line.
    seen: dict[tuple[int, int], int] = {}  # (frame, track id) -> first line
    frames, ids, types, numeric = [], [], [], []
    allowed = {17, 18} if with_score is None else ({18} if with_score else {17})
    for lineno, line in enumerate(read_text(path).splitlines(), 1):
        fields = line.split()
        if not fields:
            continue
        if len(fields) not in allowed:
            want = " or ".join(str(n) for n in sorted(allowed))
            raise DataFormatError(path, f"{len(fields)} columns, expected {want}", lineno)
        try:
            frame_value, track_value = float(fields[0]), float(fields[1])
        except ValueError:
            raise DataFormatError(path, "frame and track id must be integers", lineno) from None
        if not all(math.isfinite(v) and v == int(v) for v in (frame_value, track_value)):
            raise DataFormatError(path, f"frame and track id must be integers, got {fields[0]!r} and {fields[1]!r}", lineno)
        if abs(track_value) >= MAX_TRACK_ID:
            raise DataFormatError(path, f"track id {fields[1]} is past the limit of 2^53", lineno)
        frame, track = int(frame_value), int(track_value)
        if with_score is True and track < 0:
            raise DataFormatError(path, f"negative track id {track} (a results row names its track)", lineno)
        if frame < 0:
            raise DataFormatError(path, f"negative frame {frame}", lineno)
        if frame >= MAX_FRAMES:
            raise DataFormatError(path, f"frame {frame} is past the limit of {MAX_FRAMES:,} frames a sequence", lineno)
        values = _parse_floats(path, lineno, fields[3:])
        if fields[2] != "DontCare" and np.any(values[7:10] <= 0):
            raise DataFormatError(path, f"non-positive box size h, w, l = {values[7]:g}, {values[8]:g}, {values[9]:g}", lineno)
        if labels and track >= 0 and fields[2] != "DontCare":
            first = seen.setdefault((frame, track), lineno)
            if first != lineno:
                raise DataFormatError(path, f"track id {track} names two objects in frame {frame} (also line {first})", lineno)
        frames.append(frame)
        ids.append(track)
        types.append(fields[2])
        numeric.append(values if len(values) == 15 else np.r_[values, np.nan])
    return _objects(np.array(frames, dtype=np.int64), np.array(ids, dtype=np.int64), np.array(types, dtype=str),
                    np.array(numeric).reshape(-1, 15))


def _objects(frames: np.ndarray, ids: np.ndarray, types: np.ndarray, arr: np.ndarray) -> KittiObjects:
    return KittiObjects(
        frames=frames,
        track_ids=ids,
        types=types,
        truncation=arr[:, 0],
        occlusion=arr[:, 1].astype(np.int64),
        alpha=arr[:, 2],
        bbox2d=arr[:, 3:7],
        cam_boxes=np.c_[arr[:, 10:13], arr[:, 13], arr[:, 7:10]],
        scores=arr[:, 14].copy(),
    )


def _fast_objects(path: Path, labels: bool, allowed: set[int], results: bool = False) -> KittiObjects | None:
    """The whole file parsed in one go with every check of the slow path vectorised; None when
    any check fails (the slow path then names the line)."""
    rows = [line.split() for line in read_text(path).splitlines()]
    rows = [r for r in rows if r]
    if not rows:
        return _objects(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, dtype=str), np.zeros((0, 15)))
    width = len(rows[0])
    if width not in allowed or any(len(r) != width for r in rows):
        return None
    table = np.array(rows, dtype=object)
    try:
        head = table[:, :2].astype(np.float64)
        arr = table[:, 3:].astype(np.float64)
    except ValueError:
        return None
    types = table[:, 2].astype(str)
    frames, track = head[:, 0], head[:, 1]
    if not (np.all(np.isfinite(arr)) and np.all(np.isfinite(head)) and np.all(frames >= 0) and np.all(frames < MAX_FRAMES)):
        return None
    if not (np.all(head == np.trunc(head)) and np.all(np.abs(track) < MAX_TRACK_ID) and (not results or np.all(track >= 0))):
        return None
    objects = types != "DontCare"
    if np.any(arr[objects, 7:10] <= 0):
        return None
    frames, track = np.trunc(frames).astype(np.int64), np.trunc(track).astype(np.int64)
    if labels:
        keyed = objects & (track >= 0)
        pairs = frames[keyed] * (1 << 32) + track[keyed]
        if len(np.unique(pairs)) != len(pairs):
            return None
    if width == 17:
        arr = np.c_[arr, np.full(len(arr), np.nan)]
    return _objects(frames, track, types, arr)


@dataclass(frozen=True)
class KittiDetections:
    """Rows of a 15-column detection file ``frame,type,x1,y1,x2,y2,score,h,w,l,x,y,z,ry,alpha``.

    frames (N,), class_names (N,) str, bbox2d (N, 4), scores (N,), cam_boxes (N, 7) ``(x, y, z, ry, h, w, l)``.
    """

    frames: np.ndarray
    class_names: np.ndarray
    bbox2d: np.ndarray
    scores: np.ndarray
    cam_boxes: np.ndarray

    def __len__(self) -> int:
        return len(self.frames)


def read_detections(path: str | Path, expected_class: str | None = None) -> KittiDetections:
    """Read a detection file. ``expected_class`` (the folder name) must match every row's type
    code (1 Pedestrian, 2 Car, 3 Cyclist, AB3DMOT's); a folder of another class (a nuScenes
    detector's Truck) has no code of its own, so its rows take the folder's class whatever
    integer they carry."""
    path = check_input_file(path, "detection file", MAX_TEXT_BYTES)
    other = expected_class is not None and expected_class not in DETECTION_CODE_OF
    arr = _fast_table(path, ",", 15)
    if other and arr is not None and _detections_valid(arr, None, any_code=True):
        return _detections_from_array(arr, expected_class)
    if arr is not None and not other and _detections_valid(arr, expected_class):
        return _detections_from_array(arr)
    # Slow path: find and name the first bad line.
    rows = []
    for lineno, line in enumerate(read_text(path).splitlines(), 1):
        if not line.strip():
            continue
        fields = line.replace(" ", "").split(",")
        if len(fields) != 15:
            raise DataFormatError(path, f"{len(fields)} columns, expected 15", lineno)
        values = _parse_floats(path, lineno, fields)
        code = int(values[1])
        if values[1] != code or (code not in DETECTION_TYPE_CODES and not other):
            raise DataFormatError(path, f"unknown class code {fields[1]!r} (1=Pedestrian, 2=Car, 3=Cyclist)", lineno)
        if expected_class is not None and not other and DETECTION_TYPE_CODES[code] != expected_class:
            raise DataFormatError(
                path, f"class code {code} ({DETECTION_TYPE_CODES[code]}) in the {expected_class} folder", lineno
            )
        if values[0] < 0 or values[0] != int(values[0]):
            raise DataFormatError(path, f"frame must be a non-negative integer, got {fields[0]!r}", lineno)
        if values[0] >= MAX_FRAMES:
            raise DataFormatError(path, f"frame {int(values[0])} is past the limit of {MAX_FRAMES:,} frames a sequence", lineno)
        if np.any(values[7:10] <= 0):
            raise DataFormatError(path, f"non-positive box size h, w, l = {values[7]:g}, {values[8]:g}, {values[9]:g}", lineno)
        rows.append(values)
    return _detections_from_array(np.array(rows).reshape(-1, 15), expected_class if other else None)


def _fast_table(path: Path, delimiter: str | None, columns: int) -> np.ndarray | None:
    """Parse a numeric table in one go; None when anything is off (the caller then names the line).
    Plain decimals are read by :func:`ssda_core.data.text_rows.parse_table` (compiled, the same
    values), anything else by numpy."""
    import warnings

    from ssda_core.data.text_rows import parse_table

    if delimiter is not None:
        arr = parse_table(path.read_bytes(), delimiter, columns)
        if arr is not None:
            return arr if np.all(np.isfinite(arr)) else None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            arr = np.loadtxt(path, delimiter=delimiter, ndmin=2, dtype=np.float64)
    except ValueError:
        return None
    if arr.size == 0:
        return np.zeros((0, columns))
    if arr.shape[1] != columns or not np.all(np.isfinite(arr)):
        return None
    return arr


def _detections_valid(arr: np.ndarray, expected_class: str | None, any_code: bool = False) -> bool:
    if len(arr) == 0:
        return True
    codes = arr[:, 1]
    if not (np.all(codes == np.round(codes)) if any_code else np.all(np.isin(codes, list(DETECTION_TYPE_CODES)))):
        return False
    if expected_class is not None and not np.all(codes == DETECTION_CODE_OF[expected_class]):
        return False
    return bool(np.all(arr[:, 0] >= 0) and np.all(arr[:, 0] < MAX_FRAMES) and np.all(arr[:, 0] == np.round(arr[:, 0])) and np.all(arr[:, 7:10] > 0))


def _detections_from_array(arr: np.ndarray, class_name: str | None = None) -> KittiDetections:
    codes = arr[:, 1].astype(int)
    if class_name is not None:
        names = np.full(len(arr), class_name)
    else:  # the codes are checked before: 1, 2 or 3
        names = np.array([DETECTION_TYPE_CODES.get(c, "") for c in range(4)])[codes]
    return KittiDetections(
        frames=arr[:, 0].astype(np.int64),
        class_names=names.astype(str).reshape(-1),
        bbox2d=arr[:, 2:6],
        scores=arr[:, 6],
        cam_boxes=np.c_[arr[:, 10:13], arr[:, 13], arr[:, 7:10]],
    )


def format_detection_rows(frames, class_names, bbox2d, scores, cam_boxes) -> str:
    """Inverse of :func:`read_detections`: the 15-column text."""
    cam = np.asarray(cam_boxes).reshape(-1, 7)
    alpha = observation_angle(cam)
    lines = []
    for i in range(len(cam)):
        x1, y1, x2, y2 = bbox2d[i]
        x, y, z, ry, h, w, l = cam[i]
        lines.append(
            f"{int(frames[i])},{DETECTION_CODE_OF.get(str(class_names[i]), 0)},{x1:.4f},{y1:.4f},{x2:.4f},{y2:.4f},"
            f"{scores[i]:.4f},{h:.4f},{w:.4f},{l:.4f},{x:.4f},{y:.4f},{z:.4f},{ry:.4f},{alpha[i]:.4f}\n"
        )
    return "".join(lines)


def _score_text(score: float) -> str:
    """Six decimals where they read back exactly, else the shortest text that does: a score
    is never changed by writing it (track-mean scores rely on that, see mot_eval)."""
    text = f"{score:.6f}"
    return text if float(text) == score else repr(score)


def format_object_rows(objects: KittiObjects, with_score: bool) -> str:
    """KITTI label (17 columns) or results (18 columns) text: frame, track id, type, truncation
    (``%g``), occlusion, alpha, the 2D box, h w l, x y z, rotation_y (``%.6f``), and the score
    (:func:`_score_text`), written by :func:`ssda_core.data.text_rows.format_rows`."""
    from ssda_core.data.text_rows import format_rows

    cam = np.asarray(objects.cam_boxes, dtype=np.float64).reshape(-1, 7)
    bbox = np.asarray(objects.bbox2d, dtype=np.float64).reshape(-1, 4)
    fields = [("%d", objects.frames), ("%d", objects.track_ids), ("%s", objects.types), ("%g", objects.truncation),
              ("%d", objects.occlusion), ("%.6f", objects.alpha)]
    fields += [("%.6f", bbox[:, k]) for k in range(4)] + [("%.6f", cam[:, k]) for k in (4, 5, 6, 0, 1, 2, 3)]
    if with_score:
        fields.append((_score_text, np.asarray(objects.scores, dtype=np.float64)))
    return format_rows(fields)


def read_velodyne(path: str | Path) -> np.ndarray:
    """A KITTI ``.bin`` point cloud: float32 (x, y, z, reflectance) rows -> (N, 4) float32."""
    return read_float_sweep(path, 4, "x, y, z, reflectance")


def read_oxts_poses(path: str | Path) -> np.ndarray:
    """KITTI oxts rows -> (F, 4, 4) world-from-IMU poses (Mercator projection as in the KITTI devkit),
    the first frame's position at the origin."""
    path = Path(path)
    return oxts_poses([_oxts_row(path, lineno, line) for lineno, line in enumerate(read_text(path).splitlines(), 1)
                       if line.split()])


def read_raw_oxts_rows(files: list[Path]) -> tuple[list[str], list[np.ndarray]]:
    """A KITTI raw drive's ``oxts/data/*.txt`` (one row a file, one file a sweep) -> each file's
    row as it stands, what the tracking layout's oxts file holds one a line, and its first six
    numbers (checked), what :func:`oxts_poses` reads."""
    rows, values = [], []
    for path in files:
        lines = [(n, line) for n, line in enumerate(read_text(path).splitlines(), 1) if line.split()]
        if not lines:
            raise DataFormatError(path, "empty oxts file")
        values.append(_oxts_row(path, *lines[0]))
        rows.append(lines[0][1].strip())
    return rows, values


def _oxts_row(path: Path, lineno: int, line: str) -> np.ndarray:
    fields = line.split()
    if len(fields) < 6:
        raise DataFormatError(path, f"{len(fields)} columns, expected 30", lineno)
    return _parse_floats(path, lineno, fields[:6])


def read_imu_to_velo(path: str | Path) -> np.ndarray:
    """A KITTI raw ``calib_imu_to_velo.txt`` (rows ``R:`` 9 values, ``T:`` 3) -> (4, 4) IMU -> LiDAR."""
    path = Path(path)
    rows, lines = {}, {}
    for lineno, line in enumerate(read_text(path).splitlines(), 1):
        parts = line.split()
        if parts and parts[0] in ("R:", "T:"):
            rows[parts[0]] = np.array(_parse_floats(path, lineno, parts[1:]))
            lines[parts[0]] = lineno
    if "R:" not in rows or "T:" not in rows or rows["R:"].size != 9 or rows["T:"].size != 3:
        raise DataFormatError(path, "expected rows R: (9 values) and T: (3 values)")
    check_rotation(rows["R:"].reshape(3, 3), path, "row R:", lines["R:"])
    out = np.eye(4)
    out[:3, :3], out[:3, 3] = rows["R:"].reshape(3, 3), rows["T:"]
    return out


def oxts_poses(rows: list[np.ndarray]) -> np.ndarray:
    """(lat, lon, alt, roll, pitch, yaw) rows -> (F, 4, 4) world-from-IMU poses (Mercator
    projection as in the KITTI devkit), the first frame's position at the origin."""
    if not rows:
        return np.zeros((0, 4, 4))
    arr = np.array(rows)
    lat0 = arr[0, 0]
    scale = math.cos(lat0 * math.pi / 180.0)
    earth = 6378137.0
    poses = np.zeros((len(arr), 4, 4))
    for i, (lat, lon, alt, roll, pitch, yaw) in enumerate(arr):
        tx = scale * lon * math.pi * earth / 180.0
        ty = scale * earth * math.log(math.tan((90.0 + lat) * math.pi / 360.0))
        rx, ry_, rz = _rot("x", roll), _rot("y", pitch), _rot("z", yaw)
        poses[i, :3, :3] = rz @ ry_ @ rx
        poses[i, :3, 3] = (tx, ty, alt)
        poses[i, 3, 3] = 1.0
    poses[:, :3, 3] -= poses[0, :3, 3]
    return poses


def _rot(axis: str, a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    if axis == "x":
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    if axis == "y":
        return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def pose_to_oxts_row(pose: np.ndarray, lat0: float = 49.0) -> str:
    """Inverse of :func:`read_oxts_poses` for one pose relative to the first (planar poses suffice for
    synthetic data): 30 columns, the rest zeros."""
    earth = 6378137.0
    scale = math.cos(lat0 * math.pi / 180.0)
    ty0 = scale * earth * math.log(math.tan((90.0 + lat0) * math.pi / 360.0))
    tx, ty, alt = pose[:3, 3]
    lon = tx * 180.0 / (scale * math.pi * earth)
    lat = math.atan(math.exp((ty + ty0) / (scale * earth))) * 360.0 / math.pi - 90.0
    r = pose[:3, :3]
    yaw = math.atan2(r[1, 0], r[0, 0])
    pitch = math.asin(max(-1.0, min(1.0, -r[2, 0])))
    roll = math.atan2(r[2, 1], r[2, 2])
    vals = [lat, lon, alt, roll, pitch, yaw] + [0.0] * 24
    return " ".join(f"{v:.12g}" for v in vals) + "\n"
