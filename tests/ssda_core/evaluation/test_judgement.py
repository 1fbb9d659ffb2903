import numpy as np

from ssda_core.evaluation.judgement import ERROR_KINDS, KINDS, association_kinds, missed_matches


def test_every_kind_of_association():
    before = [4, 4, 4, -1, -1]
    after = [4, 5, -1, 7, -1]
    assert association_kinds(before, after).tolist() == ["correct", "id_switch", "truth_to_fp", "truth_to_fp", "fp_to_fp"]
    assert set(ERROR_KINDS) < set(KINDS) and "fp_to_fp" not in ERROR_KINDS
    assert association_kinds([], []).tolist() == []


def test_missed_matches():
    """Track 10 (row 0) was on object 3, is unmatched, and object 3 is detected (column 1):
    missed. Track 11 (row 1) is matched. Track 12 (row 2) was on a false positive: nothing to
    miss. Track 13 (row 3) was on object 9, which no detection holds now: not missed."""
    got = missed_matches(np.array([10, 11, 12, 13]), [1], {10: 3, 11: 3, 12: -1, 13: 9}, np.array([-1, 3, 5]))
    assert got == [(0, 1)]
