"""The observed cloud's objects (s4g_drake.world.segmentation) on hand-made clouds."""

import numpy as np

from s4g_drake.world.segmentation import FLOOR_CLEARANCE, object_points, segment
from tests.boxes import BIN, CENTRE_X, FLOOR, WALL_Y, box_at, floor


def test_the_cloud_above_the_floor_falls_into_one_segment_per_object_and_noise_is_dropped():
    first, second = box_at(WALL_Y + 0.05), box_at(WALL_Y + 0.17)
    noise = np.array([[CENTRE_X + 0.15, 0.1, FLOOR + 0.03]])
    points = object_points(np.vstack([floor(), first, second, noise]), BIN)
    assert points[:, 2].min() >= FLOOR + FLOOR_CLEARANCE
    labels = segment(points)
    assert set(labels.tolist()) == {-1, 0, 1}
    assert labels[-1] == -1, "a lone point is noise"
    assert len(np.unique(labels[:len(points) - 1])) == 2
    touching = segment(object_points(np.vstack([first, box_at(WALL_Y + 0.05 + 0.038)]), BIN))
    assert set(touching.tolist()) == {0}, "objects that touch are one segment"
