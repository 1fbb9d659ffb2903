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


def _loadtxt(data: bytes, columns: int):
    import io
    import warnings

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            arr = np.loadtxt(io.StringIO(data.decode()), delimiter=",", ndmin=2, dtype=np.float64)
    except ValueError:
        return None
    return arr.reshape(-1, columns) if arr.size == 0 or arr.shape[1] == columns else None


_number = st.one_of(
    st.floats(allow_nan=False, allow_infinity=False).map(repr),
    st.floats(-1e4, 1e4).map(lambda x: f"{x:.4f}"),
    st.decimals(allow_nan=False, allow_infinity=False, places=20).map(str),
    st.decimals(allow_nan=False, allow_infinity=False, places=3).map(str),
    st.from_regex(r"[+-]?(\d{0,20}\.?\d{0,20})([eE][+-]?\d{1,4})?", fullmatch=True),
    st.sampled_from(["nan", "inf", "-0", "-0.0", ".5", "5.", "1_0", "#", "", " ", "0e-50", "0e99999", "1e22", "9007199254740993"]),
)


@settings(max_examples=300, deadline=None)
@given(st.lists(st.lists(_number, min_size=1, max_size=4), max_size=6), st.sampled_from(["\n", "\r\n"]),
       st.sampled_from(["", " "]))
def test_the_compiled_table_parser_reads_what_loadtxt_reads_bit_for_bit(lines, newline, pad):
    from ssda_core.data.text_rows import parse_table

    columns = max((len(fields) for fields in lines), default=3)
    data = newline.join(f"{pad},{pad}".join(fields) for fields in lines).encode()
    parsed = parse_table(data, ",", columns)
    if parsed is not None:  # it never reads what the general parser would not, nor a different value
        reference = _loadtxt(data, columns)
        assert reference is not None and reference.shape == parsed.shape
        assert np.array_equal(reference.view(np.int64), parsed.view(np.int64))


def test_the_compiled_table_parser_takes_a_real_detection_file(kitti_root):
    from ssda_core.data.text_rows import parse_table

    path = next((kitti_root / "detections").glob("*/Car/0001.txt"), None) or next((kitti_root / "detections").rglob("*.txt"))
    parsed = parse_table(path.read_bytes(), ",", 15)
    assert parsed is not None and len(parsed) > 100
    assert np.array_equal(parsed.view(np.int64), np.loadtxt(path, delimiter=",", ndmin=2).view(np.int64))


@settings(max_examples=100, deadline=None)
@given(st.lists(st.tuples(*[st.floats(-1e5, 1e5).map(lambda x: f"{x:.4f}")] * 3), min_size=1, max_size=20))
def test_plain_decimals_always_take_the_compiled_path(rows):
    from ssda_core.data.text_rows import parse_table

    data = "".join(",".join(r) + "\n" for r in rows).encode()
    parsed = parse_table(data, ",", 3)
    assert parsed is not None and np.array_equal(parsed.view(np.int64), _loadtxt(data, 3).view(np.int64))
