import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from ssda_core.data.text_rows import format_rows


def _python(ints, floats, names):
    return "".join("%d %.6f %s %.6f\n" % (i, f, n, -f) for i, f, n in zip(ints.tolist(), floats.tolist(), names.tolist()))


def _compiled(ints, floats, names):
    return format_rows([("%d", ints), ("%.6f", floats), ("%s", names), ("%.6f", -floats)])


def test_compiled_rows_are_pythons_percent_formatting_on_the_hard_cases():
    rng = np.random.default_rng(0)
    ties = np.arange(-300, 300) / 128.0  # exact halves at the 7th decimal: round half to even
    near_half = (np.arange(1000) + 0.5) / 1e6 + rng.choice([-1, 1], 1000) * 10.0 ** rng.uniform(-15, -9, 1000)
    special = np.array([0.0, -0.0, -1e-9, 1e-9, 5e-7, -5e-7, 4.9999999e-7, 999999.9999995, 1e6, -1e6, 1e7, 1e20, -1e300,
                        np.nan, np.inf, -np.inf, 2.0 ** -16, 0.1, 0.7451171875])
    floats = np.concatenate([ties, near_half, special, rng.normal(0, 50, 5000), rng.uniform(-1e5, 1e5, 5000)])
    ints = rng.integers(-(2 ** 62), 2 ** 62, len(floats))
    ints[:3] = [0, -1, np.iinfo(np.int64).max]
    names = rng.choice(np.array(["Car", "Pedestrian", "Cyclist", "Truck"]), len(floats))
    assert _compiled(ints, floats, names) == _python(ints, floats, names)
    assert format_rows([("%d", np.array([np.iinfo(np.int64).min, 7]))]) == "%d\n7\n" % np.iinfo(np.int64).min
    assert format_rows([("%d", np.zeros(0, np.int64))]) == ""


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.integers(-(2 ** 63) + 1, 2 ** 63 - 1), st.floats(allow_nan=True, allow_infinity=True),
                          st.text(alphabet="abcXYZ_-é", min_size=1, max_size=5)), min_size=1, max_size=30))
def test_compiled_rows_equal_python_on_any_values(rows):
    ints, floats, names = (np.array(c) for c in zip(*rows))
    assert _compiled(ints.astype(np.int64), floats.astype(np.float64), names) == _python(ints, floats.astype(np.float64), names)
