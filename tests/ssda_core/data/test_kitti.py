import numpy as np
import pytest

from ssda_core.data.geometry import wrap_angle
from ssda_core.data.kitti import (
    Calibration,
    KittiObjects,
    camera_to_lidar,
    camera_to_pseudo_lidar,
    format_object_rows,
    lidar_to_camera,
    read_calibration,
    read_detections,
    read_objects,
    read_velodyne,
)
from ssda_core.errors import DataFormatError, MissingDataError

LABEL = "0 3 Car 0 0 -1.793451 296.744956 161.752147 455.226042 292.372804 2.000000 1.823255 4.433886 -4.552284 1.858523 13.410495 -2.115488\n"
DET = "0,2,786.7492,180.1760,1241.0000,374.0000,12.2286,1.5206,1.6824,4.4501,2.9312,1.6089,6.4281,-1.5828,-2.0107\n"


def test_round_trip_on_every_labelled_box(kitti_dataset):
    total = 0
    for seq in kitti_dataset.sequences():
        lab = seq.labels.select(seq.labels.types != "DontCare")
        lidar = camera_to_lidar(lab.cam_boxes, seq.calibration)
        back = lidar_to_camera(lidar, seq.calibration)
        assert np.allclose(back[:, [0, 1, 2, 4, 5, 6]], lab.cam_boxes[:, [0, 1, 2, 4, 5, 6]], atol=1e-6, rtol=0)
        assert np.all(np.abs(wrap_angle(back[:, 3] - lab.cam_boxes[:, 3])) < 1e-6)
        assert np.all(lidar[:, 3] >= -np.pi) and np.all(lidar[:, 3] < np.pi)
        total += len(lab)
    assert total > 40000


def test_lidar_box_is_above_ground_and_ahead(kitti_dataset):
    seq = kitti_dataset.sequence(1)
    gt = seq.gt.of_class("Car")
    # Cars are in front of the sensor and their centres lie about 1 m below it (HDL-64 at 1.73 m).
    assert np.median(gt.params[:, 0]) > 3
    assert -1.6 < np.median(gt.params[:, 2]) < -0.3


def test_pseudo_lidar_is_rigid():
    cam = np.array([[1.0, 1.5, 10.0, 0.3, 1.5, 1.6, 4.0], [-2.0, 1.7, 20.0, -2.0, 1.8, 0.6, 0.8]])
    p = camera_to_pseudo_lidar(cam)
    assert np.allclose(p[:, 4:], cam[:, [6, 5, 4]])
    assert np.allclose(np.linalg.norm(p[0, :3] - p[1, :3]), np.linalg.norm((cam[0, :3] - [0, 0.75, 0]) - (cam[1, :3] - [0, 0.9, 0])))


def test_identity_calibration_round_trip():
    calib = Calibration.identity()
    b = np.array([[10.0, -2.0, -0.8, 0.4, 4.0, 1.7, 1.5]])
    assert np.allclose(lidar_to_camera(b, calib)[0, :3], [2.0, 0.8 + 0.75, 10.0])
    assert np.allclose(camera_to_lidar(lidar_to_camera(b, calib), calib), b)


def test_calibration_reads_both_spellings(tmp_path, kitti_root):
    text = (kitti_root / "training/calib/0000.txt").read_text()
    old = text.replace("R0_rect:", "R_rect").replace("Tr_velo_to_cam:", "Tr_velo_cam").replace("Tr_imu_to_velo:", "Tr_imu_velo")
    (tmp_path / "old.txt").write_text(old)
    a = read_calibration(kitti_root / "training/calib/0000.txt")
    b = read_calibration(tmp_path / "old.txt")
    assert np.allclose(a.velo_to_rect, b.velo_to_rect) and np.allclose(a.Tr_imu_to_velo, b.Tr_imu_to_velo)


@pytest.mark.parametrize("rect", ["0 0 0 0 0 0 0 0 0", "1 0 0 0 1 0 0 0 1.0001e-9", "1 0 0 0 1 0 0 0 -1", "1.01 0 0 0 1 0 0 0 1"])
def test_a_calibration_rotation_that_is_not_one_is_refused(tmp_path, kitti_root, rect):
    """A singular R_rect gave a 62-line LinAlgError traceback; a skewed one gave wrong boxes silently."""
    lines = (kitti_root / "training/calib/0000.txt").read_text().splitlines()
    k = next(i for i, line in enumerate(lines) if line.startswith("R0_rect") or line.startswith("R_rect"))
    lines[k] = "R_rect " + rect
    (tmp_path / "bad.txt").write_text("\n".join(lines) + "\n")
    with pytest.raises(DataFormatError, match=rf"bad.txt:{k + 1}: calibration row 'R0_rect' is not a rotation"):
        read_calibration(tmp_path / "bad.txt")


@pytest.mark.parametrize(
    "line, problem",
    [
        (LABEL.replace(" -2.115488", ""), "16 columns, expected 17"),
        (LABEL.replace("2.000000 1.823255", "nan 1.823255"), "NaN or infinite"),
        (LABEL.replace("2.000000 1.823255", "inf 1.823255"), "NaN or infinite"),
        (LABEL.replace("2.000000 1.823255", "0.000000 1.823255"), "non-positive box size"),
        (LABEL.replace("1.823255 4.433886", "-1.823255 4.433886"), "non-positive box size"),
        (LABEL.replace("296.744956", "abc"), "non-numeric value 'abc'"),
        (LABEL, "track id 3 names two objects in frame 0 (also line 1)"),
        (LABEL.replace("0 3 Car", "1000000000 3 Car"), "frame 1000000000 is past the limit of 100,000 frames"),
    ],
)
def test_bad_label_lines_name_file_and_line(tmp_path, line, problem):
    path = tmp_path / "0000.txt"
    path.write_text(LABEL + line)
    with pytest.raises(DataFormatError) as e:
        read_objects(path, with_score=False)
    assert e.value.line == 2 and problem in str(e.value) and str(path) in str(e.value)
    assert "\n" not in str(e.value)


@pytest.mark.parametrize(
    "line, problem",
    [
        (DET.replace(",-2.0107", ""), "14 columns, expected 15"),
        (DET.replace("12.2286", "nan"), "NaN or infinite"),
        (DET.replace("1.5206", "-1.5206"), "non-positive box size"),
        (DET.replace("0,2,", "0,7,"), "unknown class code"),
        (DET.replace("0,2,", "0,1,"), "in the Car folder"),
        (DET.replace("0,2,", "1000000000,2,"), "frame 1000000000 is past the limit of 100,000 frames"),
    ],
)
def test_bad_detection_lines(tmp_path, line, problem):
    path = tmp_path / "0000.txt"
    path.write_text(DET + DET + line)
    with pytest.raises(DataFormatError) as e:
        read_detections(path, expected_class="Car")
    assert e.value.line == 3 and problem in str(e.value)


def test_truncated_velodyne(tmp_path):
    path = tmp_path / "000000.bin"
    np.arange(40, dtype=np.float32).tofile(path)
    assert read_velodyne(path).shape == (10, 4)
    path.write_bytes(path.read_bytes()[:-6])
    with pytest.raises(DataFormatError, match="truncated"):
        read_velodyne(path)


def test_missing_calibration(tmp_path):
    with pytest.raises(MissingDataError, match="calibration file not found"):
        read_calibration(tmp_path / "0000.txt")


def test_results_scores_are_written_losslessly(tmp_path):
    scores = np.array([3.2407, -0.5214996337890625, 0.1 + 0.2, 7.0])
    n = len(scores)
    objects = KittiObjects(
        frames=np.arange(n), track_ids=np.arange(n), types=np.array(["Car"] * n), truncation=np.zeros(n),
        occlusion=np.zeros(n, np.int64), alpha=np.zeros(n), bbox2d=np.tile([1.0, 2.0, 30.0, 40.0], (n, 1)),
        cam_boxes=np.tile([1.0, 1.5, 20.0, 0.1, 1.5, 1.6, 4.0], (n, 1)), scores=scores,
    )
    text = format_object_rows(objects, with_score=True)
    assert [line.split()[-1] for line in text.splitlines()] == ["3.240700", "-0.5214996337890625", "0.30000000000000004", "7.000000"]
    path = tmp_path / "0000.txt"
    path.write_text(text)
    assert np.array_equal(read_objects(path, with_score=True).scores, scores)  # bit for bit
