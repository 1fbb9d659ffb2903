import json
import shutil

from conftest import run_cli


def test_help_lists_commands():
    r = run_cli("--help")
    assert r.returncode == 0
    assert "info" in r.stdout


def test_info_json_on_kitti(kitti_root):
    r = run_cli("info", kitti_root, "--json")
    assert r.returncode == 0, r.stderr
    data = json.loads(r.stdout)
    assert data["sequences"] == 21 and data["frames"] == 8008 and data["track_ids"] == 917
    assert data["detections"]["pointrcnn"] == {"Car": 48553, "Cyclist": 8456, "Pedestrian": 23462}
    assert data["has_points"] is False


def _copy_seq(kitti_root, tmp_path, seq="0012"):
    root = tmp_path / "ds"
    for sub in ("training/label_02", "training/calib"):
        (root / sub).mkdir(parents=True)
        shutil.copy(kitti_root / sub / f"{seq}.txt", root / sub / f"{seq}.txt")
    det = root / "detections/pointrcnn/Car"
    det.mkdir(parents=True)
    shutil.copy(kitti_root / "detections/pointrcnn/Car" / f"{seq}.txt", det / f"{seq}.txt")
    return root


def _assert_one_line_error(r, *needles):
    assert r.returncode == 2, (r.stdout, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert "Traceback" not in r.stderr
    for n in needles:
        assert n in lines[0], lines[0]


def test_bad_label_line_exits_2(kitti_root, tmp_path):
    root = _copy_seq(kitti_root, tmp_path)
    path = root / "training/label_02/0012.txt"
    lines = path.read_text().splitlines()
    lines[4] = lines[4].rsplit(" ", 1)[0]
    path.write_text("\n".join(lines) + "\n")
    _assert_one_line_error(run_cli("info", root), "0012.txt:5", "16 columns, expected 17")


def test_bad_detection_value_exits_2(kitti_root, tmp_path):
    root = _copy_seq(kitti_root, tmp_path)
    path = root / "detections/pointrcnn/Car/0012.txt"
    lines = path.read_text().splitlines()
    f = lines[2].split(",")
    f[7] = "nan"
    lines[2] = ",".join(f)
    path.write_text("\n".join(lines) + "\n")
    _assert_one_line_error(run_cli("info", root), "0012.txt:3", "NaN")


def test_missing_calibration_exits_2(kitti_root, tmp_path):
    root = _copy_seq(kitti_root, tmp_path)
    (root / "training/calib/0012.txt").unlink()
    _assert_one_line_error(run_cli("info", root), "calib/0012.txt", "calibration file not found")


def test_truncated_bin_exits_2(kitti_root, tmp_path):
    import numpy as np

    from ssda_core.datasets import open_dataset
    from ssda_core.errors import DataFormatError

    root = _copy_seq(kitti_root, tmp_path)
    velo = root / "training/velodyne/0012"
    velo.mkdir(parents=True)
    np.zeros(4 * 10, np.float32).tofile(velo / "000000.bin")
    (velo / "000000.bin").write_bytes((velo / "000000.bin").read_bytes()[:-3])
    try:
        open_dataset(root).sequence(12)[0].points
    except DataFormatError as e:
        assert "000000.bin" in str(e) and "truncated" in str(e)
    else:
        raise AssertionError("truncated .bin was accepted")


def test_unknown_split_exits_2(kitti_root):
    _assert_one_line_error(run_cli("info", kitti_root, "--split", "nope"), "unknown split 'nope'")


def test_missing_dataset_exits_2(tmp_path):
    _assert_one_line_error(run_cli("info", tmp_path / "nothing"), "dataset folder not found")
