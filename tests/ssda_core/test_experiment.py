import numpy as np

from ssda_core.experiment import _pseudo_label_errors


def test_pseudo_label_errors_split_switches_from_false_positive_links():
    """Track 1: truth 5, 5, 6 (a right link, a switch); track 2: truth -1, -1 (a false-positive
    link); track 3: truth 7, -1 (a link to a false positive). Frames out of order on purpose."""
    shard = {
        "track": np.array([1, 2, 1, 3, 1, 2, 3]),
        "frame": np.array([2, 0, 0, 4, 1, 1, 5]),
        "truth": np.array([6, -1, 5, 7, 5, -1, -1]),
        "ac": np.array([0.4, 1.0, 1.0, 1.0, 0.9, 0.7, 0.6]),
    }
    got = _pseudo_label_errors([shard])
    assert got["wrong_associations"] == 0.75
    assert got["switches"] == 0.25 and got["false_positive_links"] == 0.5
    assert np.isclose(got["mean_ac_wrong"], np.mean([0.4, 0.7, 0.6])) and got["mean_ac_right"] == 0.9
