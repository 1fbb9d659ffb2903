"""The label-free detector on scenes whose objects are known: boxes of points on a ground."""

import numpy as np
import pytest

from ssda_core.data.geometry import iou3d_matrix
from ssda_core.detection import GeometricConfig, detect_points
from ssda_core.errors import ConfigError


def _surface(rng, box, faces, n=400):
    """Points on the given faces ("back", "left", "right", "front", "top") of a LiDAR-frame box
    (x, y, z centre, yaw, l, w, h)."""
    x, y, z, yaw, length, width, height = box
    parts = []
    for face in faces:
        u = rng.uniform(-0.5, 0.5, n)
        v = rng.uniform(-0.5, 0.5, n)
        local = {"back": (np.full(n, -0.5), u, v), "front": (np.full(n, 0.5), u, v),
                 "left": (u, np.full(n, 0.5), v), "right": (u, np.full(n, -0.5), v), "top": (u, v, np.full(n, 0.5))}[face]
        p = np.c_[local[0] * length, local[1] * width, local[2] * height]
        c, s = np.cos(yaw), np.sin(yaw)
        parts.append(np.c_[x + c * p[:, 0] - s * p[:, 1], y + s * p[:, 0] + c * p[:, 1], z + p[:, 2]])
    return np.concatenate(parts)


def _scene(rng, ground_z=-1.73):
    road = np.c_[rng.uniform(-40, 40, (30000, 2)), ground_z + rng.normal(0, 0.02, 30000)]
    car = np.array([12.0, -4.0, ground_z + 0.75, 0.3, 4.2, 1.8, 1.5])
    pedestrian = np.array([8.0, 5.0, ground_z + 0.85, 0.0, 0.6, 0.6, 1.7])
    wall = np.array([0.0, 15.0, ground_z + 1.5, 0.0, 40.0, 0.3, 3.0])
    # The car shows the sensor its back and its left side (an L), the pedestrian its front.
    points = np.r_[road, _surface(rng, car, ("back", "left")), _surface(rng, pedestrian, ("back",), 80),
                   _surface(rng, wall, ("right",), 3000)]
    return points, car, pedestrian


@pytest.mark.parametrize("ground", ["grid", "plane"])
def test_finds_the_car_and_the_pedestrian_and_drops_the_wall(ground):
    points, car, pedestrian = _scene(np.random.default_rng(0))
    found = detect_points(points, GeometricConfig(ground=ground))
    names = found.boxes.class_names.tolist()
    assert sorted(names) == ["Car", "Pedestrian"], names
    assert found.dropped >= 1  # the wall
    got_car = found.boxes.params[names.index("Car")]
    assert iou3d_matrix(got_car[None], car[None])[0, 0] > 0.6
    got_ped = found.boxes.params[names.index("Pedestrian")]
    assert np.hypot(*(got_ped[:2] - pedestrian[:2])) < 0.5
    assert np.all((found.boxes.scores > 0) & (found.boxes.scores < 1))
    assert set(found.seconds) == {"ground", "cluster", "fit"}


def test_a_car_seen_from_behind_only_is_a_car_grown_away_from_the_sensor():
    rng = np.random.default_rng(1)
    road = np.c_[rng.uniform(-40, 40, (30000, 2)), -1.73 + rng.normal(0, 0.02, 30000)]
    car = np.array([15.0, 0.0, -1.73 + 0.75, 0.0, 4.2, 1.8, 1.5])  # straight ahead: only its back shows
    found = detect_points(np.r_[road, _surface(rng, car, ("back",))])
    assert found.boxes.class_names.tolist() == ["Car"]
    box = found.boxes.params[0]
    assert box[0] > car[0] - 0.5  # grown forward, behind its back, not towards the sensor
    assert iou3d_matrix(box[None], car[None])[0, 0] > 0.5


def test_ground_on_a_slope_is_ground():
    """A road rising 5 % away from the sensor: the grid ground keeps it ground (a single
    horizontal plane at the sensor's feet would not)."""
    rng = np.random.default_rng(2)
    xy = rng.uniform(-40, 40, (40000, 2))
    road = np.c_[xy, -1.73 + 0.05 * np.abs(xy[:, 0])]
    found = detect_points(road)
    assert len(found.boxes) == 0 and found.dropped == 0


def test_bad_points_and_settings_are_refused():
    with pytest.raises(ValueError, match="finite"):
        detect_points(np.array([[0.0, 0.0, np.nan]]))
    with pytest.raises(ValueError, match="shape"):
        detect_points(np.zeros((4, 2)))
    with pytest.raises(ConfigError, match="clustering"):
        GeometricConfig(clustering="kmeans")
    with pytest.raises(ConfigError, match="cluster_cell"):
        GeometricConfig(cluster_cell=0)
    assert len(detect_points(np.zeros((0, 4))).boxes) == 0


def test_a_field_of_view_keeps_the_boxes_ahead_only():
    """The car is 18 degrees right of ahead, the pedestrian 32 left: a 50-degree field keeps the
    car alone (as a front camera's labels would), and the points outside it still shape it."""
    points, car, _ = _scene(np.random.default_rng(0))
    found = detect_points(points, GeometricConfig(fov_deg=50))
    assert found.boxes.class_names.tolist() == ["Car"]
    assert iou3d_matrix(found.boxes.params[:1], car[None])[0, 0] > 0.6
    with pytest.raises(ConfigError, match="fov_deg"):
        GeometricConfig(fov_deg=0)


def test_a_car_under_a_tree_is_found_below_the_canopy():
    """A parked car with a tree beside it whose crown hangs over its roof: in bird's-eye view
    car, trunk and crown are one cluster 4 m tall, which no class fits. Below the 3 m overhang
    cut the car and the trunk are apart, and the car is a car."""
    rng = np.random.default_rng(3)
    ground_z = -1.73
    road = np.c_[rng.uniform(-40, 40, (30000, 2)), ground_z + rng.normal(0, 0.02, 30000)]
    car = np.array([14.0, 6.0, ground_z + 0.75, 0.0, 4.2, 1.8, 1.5])
    trunk = np.array([14.0, 8.2, ground_z + 1.75, 0.0, 0.3, 0.3, 3.5])
    crown = np.array([14.0, 7.5, ground_z + 3.6, 0.0, 4.0, 3.5, 0.6])  # 3.3-3.9 m up, over the roof
    points = np.r_[road, _surface(rng, car, ("back", "right")), _surface(rng, trunk, ("right", "back"), 150),
                   _surface(rng, crown, ("right", "back", "top"), 500)]
    assert "Car" not in detect_points(points, GeometricConfig(overhang_height=0)).boxes.class_names.tolist()
    found = detect_points(points)
    assert found.boxes.class_names.tolist() == ["Car"]
    assert iou3d_matrix(found.boxes.params, car[None])[0, 0] > 0.6
    with pytest.raises(ConfigError, match="overhang_height"):
        GeometricConfig(overhang_height=-1)


def test_the_vehicle_the_sensor_rides_on_is_not_an_object():
    """nuScenes' sweeps keep returns from the ego vehicle's own roof and body around the sensor:
    a car-sized cluster whose box covers the sensor is that vehicle, not a detection."""
    rng = np.random.default_rng(4)
    road = np.c_[rng.uniform(-40, 40, (30000, 2)), -1.84 + rng.normal(0, 0.02, 30000)]
    ego = np.array([0.3, 0.0, -1.84 + 0.8, 0.0, 4.5, 1.9, 1.6])
    found = detect_points(np.r_[road, _surface(rng, ego, ("left", "right", "front", "back"), 300)])
    assert len(found.boxes) == 0 and found.dropped == 1
