"""Every parser, fed arbitrary text or bytes: a value or the one typed error, never another
exception (hypothesis); a valid file round-trips through the writer and the reader."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ssda_core.data.kitti import (
    KittiObjects,
    format_object_rows,
    read_calibration,
    read_detections,
    read_objects,
    read_oxts_poses,
    read_velodyne,
)
from ssda_core.errors import SsdaError
from ssda_core.io import read_json

FUZZ = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])

# Text that looks like the files: numbers, separators, words, odd floats, and anything else.
TOKENS = st.sampled_from(["0", "1", "-1", "2", "3", "1.5", "-2.7", "1e9", "1e400", "nan", "inf", "-inf", "Car",
                          "Pedestrian", "DontCare", "Van", ",", " ", "  ", "\t", "\n", "R_rect", "R0_rect:", "P2:",
                          "Tr_velo_cam", "Tr_velo_to_cam:", "Tr_imu_velo", "x", "", "1000000000", "0.0"])
FILE_TEXT = st.one_of(st.lists(TOKENS, max_size=80).map("".join), st.text(max_size=300))
FILE_BYTES = st.one_of(FILE_TEXT.map(str.encode), st.binary(max_size=200))


def _parses_or_typed_error(fn, path):
    try:
        fn(path)
    except SsdaError as e:
        assert "\n" not in str(e), str(e)


@FUZZ
@given(text=FILE_BYTES)
def test_label_and_results_files(tmp_path, text):
    path = tmp_path / "0000.txt"
    path.write_bytes(text)
    for with_score in (None, True, False):
        _parses_or_typed_error(lambda p, w=with_score: read_objects(p, with_score=w), path)


@FUZZ
@given(text=FILE_BYTES)
def test_detection_files(tmp_path, text):
    path = tmp_path / "0000.txt"
    path.write_bytes(text)
    _parses_or_typed_error(lambda p: read_detections(p, expected_class="Car"), path)
    _parses_or_typed_error(read_detections, path)


@FUZZ
@given(text=FILE_BYTES)
def test_calibration_and_oxts_files(tmp_path, text):
    path = tmp_path / "0000.txt"
    path.write_bytes(text)
    _parses_or_typed_error(read_calibration, path)
    _parses_or_typed_error(read_oxts_poses, path)


@FUZZ
@given(data=st.binary(max_size=200))
def test_velodyne_and_json_bytes(tmp_path, data):
    path = tmp_path / "000000.bin"
    path.write_bytes(data)
    _parses_or_typed_error(read_velodyne, path)
    json_path = tmp_path / "splits.json"
    json_path.write_bytes(data)
    _parses_or_typed_error(read_json, json_path)


PCD_LINES = st.sampled_from(["VERSION .7", "FIELDS x y z", "FIELDS x y z intensity", "FIELDS a b", "SIZE 4 4 4",
                             "SIZE 4 4 4 4", "SIZE 3 4 4", "TYPE F F F", "TYPE F F F F", "TYPE X F F", "COUNT 1 1 1",
                             "COUNT 0 1 1", "WIDTH 2", "WIDTH -1", "WIDTH x", "HEIGHT 1", "POINTS 2", "POINTS 3",
                             "POINTS 99999999999", "DATA ascii", "DATA binary", "DATA binary_compressed", "DATA other",
                             "# comment", "", "1 2 3", "1 2 3 4", "nan nan nan"])


@FUZZ
@given(lines=st.lists(PCD_LINES, max_size=14), tail=st.binary(max_size=40))
def test_pcd_headers(tmp_path, lines, tail):
    """A .pcd's header against its data: a checked header, or one line; never open3d's guess."""
    from ssda_core.data.raw import read_pcd

    path = tmp_path / "000000.pcd"
    path.write_bytes("\n".join(lines).encode() + b"\n" + tail)
    _parses_or_typed_error(read_pcd, path)


FINITE = st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False)


@FUZZ
@given(rows=st.lists(st.tuples(st.integers(0, 2000), st.integers(0, 50), st.sampled_from(["Car", "Pedestrian", "Cyclist"]),
                               FINITE, FINITE, FINITE, st.floats(0.1, 10), st.floats(0.1, 10), st.floats(0.1, 10),
                               st.floats(-3.1, 3.1), FINITE), max_size=20,
                     unique_by=lambda r: (r[0], r[1])))
def test_results_files_round_trip(tmp_path, rows):
    n = len(rows)
    objs = KittiObjects(
        frames=np.array([r[0] for r in rows], np.int64), track_ids=np.array([r[1] for r in rows], np.int64),
        types=np.array([r[2] for r in rows], dtype=str), truncation=np.zeros(n), occlusion=np.zeros(n, np.int64),
        alpha=np.zeros(n), bbox2d=np.tile([0.0, 0.0, 10.0, 10.0], (n, 1)),
        cam_boxes=np.array([[r[3], r[4], r[5], r[9], r[6], r[7], r[8]] for r in rows]).reshape(-1, 7),
        scores=np.array([r[10] for r in rows]))
    path = tmp_path / "0000.txt"
    path.write_text(format_object_rows(objs, with_score=True))
    back = read_objects(path, with_score=True)
    assert np.array_equal(back.frames, objs.frames) and np.array_equal(back.track_ids, objs.track_ids)
    assert list(back.types) == list(objs.types)
    assert np.allclose(back.cam_boxes, objs.cam_boxes, atol=1e-3) and np.allclose(back.scores, objs.scores, atol=1e-3)


# AV2 feather files: every column of any arrow type (numbers with NaN / inf / nulls, strings,
# booleans), some missing, any length; read through the loader as a user's log would be.
_AV2_VALUE_COLUMNS = st.sampled_from(["int", "float", "string", "bool", "null"])


def _column(kind: str, n: int, draw):
    import pyarrow as pa

    if kind == "int":
        return pa.array(draw(st.lists(st.one_of(st.none(), st.integers(-2**62, 2**62)), min_size=n, max_size=n)), pa.int64())
    if kind == "float":
        return pa.array(draw(st.lists(st.one_of(st.none(), st.floats(allow_nan=True, allow_infinity=True)), min_size=n, max_size=n)),
                        pa.float64())
    if kind == "string":
        return pa.array(draw(st.lists(st.one_of(st.none(), st.text(max_size=8)), min_size=n, max_size=n)), pa.string())
    if kind == "bool":
        return pa.array(draw(st.lists(st.booleans(), min_size=n, max_size=n)), pa.bool_())
    return pa.nulls(n)


@st.composite
def _feather_table(draw, columns: tuple[str, ...]):
    import pyarrow as pa

    n = draw(st.integers(0, 6))
    present = [c for c in columns if draw(st.integers(0, 12)) > 0]  # now and then a column is missing
    return pa.table({c: _column(draw(_AV2_VALUE_COLUMNS), n, draw) for c in present}) if present else pa.table({"x": pa.nulls(n)})


@st.composite
def _valid_leaning_annotations(draw):
    """Annotation tables of the right types, with odd values: the path most users' files take."""
    import pyarrow as pa

    n = draw(st.integers(0, 6))
    floats = st.floats(allow_nan=True, allow_infinity=True)
    cols = {"timestamp_ns": pa.array(draw(st.lists(st.integers(0, 2**62), min_size=n, max_size=n)), pa.int64()),
            "track_uuid": pa.array(draw(st.lists(st.text(max_size=4), min_size=n, max_size=n)), pa.string()),
            "category": pa.array(draw(st.lists(st.sampled_from(["REGULAR_VEHICLE", "PEDESTRIAN", "BUS", ""]), min_size=n, max_size=n)), pa.string()),
            "num_interior_pts": pa.array(draw(st.lists(st.integers(-5, 10**6), min_size=n, max_size=n)), pa.int64())}
    for c in ("length_m", "width_m", "height_m", "qw", "qx", "qy", "qz", "tx_m", "ty_m", "tz_m"):
        cols[c] = pa.array(draw(st.lists(floats, min_size=n, max_size=n)), pa.float64())
    return pa.table(cols)


def _read_av2(root):
    from ssda_core.data.av2 import Av2Sequence

    seq = Av2Sequence(root)
    for f in seq:  # frames, poses and sweeps: everything a command reads
        _ = f.points


@FUZZ
@given(annotations=st.one_of(_feather_table(_ANNOTATION_COLUMNS_FUZZ := (
    "timestamp_ns", "track_uuid", "category", "length_m", "width_m", "height_m", "qw", "qx", "qy", "qz", "tx_m", "ty_m",
    "tz_m", "num_interior_pts")), _valid_leaning_annotations()),
       poses=_feather_table(("timestamp_ns", "qw", "qx", "qy", "qz", "tx_m", "ty_m", "tz_m")),
       sweep=_feather_table(("x", "y", "z", "intensity")))
def test_av2_feather_columns(tmp_path, annotations, poses, sweep):
    from pyarrow import feather

    root = tmp_path / "log"
    (root / "sensors" / "lidar").mkdir(parents=True, exist_ok=True)
    feather.write_feather(annotations, root / "annotations.feather")
    feather.write_feather(poses, root / "city_SE3_egovehicle.feather")
    stamps = annotations.column("timestamp_ns").to_pylist() if "timestamp_ns" in annotations.column_names else []
    stamp = next((s for s in stamps if isinstance(s, int) and s >= 0), 0)
    for old in (root / "sensors" / "lidar").glob("*.feather"):
        old.unlink()
    feather.write_feather(sweep, root / "sensors" / "lidar" / f"{stamp}.feather")
    _parses_or_typed_error(_read_av2, root)


# A field of a nuScenes record replaced by any JSON value (or removed): the reader gives boxes or one typed error.
JSON_VALUES = st.recursive(st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=8),
                           lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=4), inner, max_size=3),
                           max_leaves=6)
NUSCENES_TABLES = ("sample_annotation", "sample", "sample_data", "ego_pose", "calibrated_sensor", "instance", "category", "scene")


@pytest.fixture(scope="module")
def tiny_nuscenes(tmp_path_factory):
    from ssda_core.sim.nuscenes_format import write_nuscenes_dataset
    from ssda_core.sim.world import LidarConfig, SimConfig

    root = tmp_path_factory.mktemp("nus") / "sim"
    write_nuscenes_dataset(root, 1, SimConfig(frames=6, actors=6, lidar=LidarConfig(beams=4, azimuth_steps=64)), seed=1)
    return root


@FUZZ
@given(table=st.sampled_from(NUSCENES_TABLES), row=st.integers(0, 1000), field=st.integers(0, 20),
       value=st.one_of(st.just("<removed>"), JSON_VALUES), results=st.booleans())
def test_nuscenes_records(tiny_nuscenes, tmp_path_factory, table, row, field, value, results):
    import json
    import shutil

    from ssda_core.data.nuscenes import NuScenesDataset

    root = tmp_path_factory.mktemp("case")
    shutil.copytree(tiny_nuscenes / "v1.0-mini", root / "v1.0-mini")
    shutil.copytree(tiny_nuscenes / "detections", root / "detections")
    if results:  # a box of the detector's results JSON instead of a table record
        path = root / "detections" / "simulated.json"
        data = json.loads(path.read_text())
        boxes = [b for v in data["results"].values() for b in v]
        records = boxes
    else:
        path = root / "v1.0-mini" / f"{table}.json"
        data = records = json.loads(path.read_text())
    if records:
        rec = records[row % len(records)]
        key = sorted(rec)[field % len(rec)]
        if value == "<removed>":
            del rec[key]
        else:
            rec[key] = value
    path.write_text(json.dumps(data))

    def read():
        ds = NuScenesDataset(root)
        for scene in ds.sequences():
            scene.timestamps, scene.gt, scene.detections("simulated")
            if len(scene):
                scene[0]

    _parses_or_typed_error(lambda _: read(), root)
