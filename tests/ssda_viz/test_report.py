"""The confidence report: numbers on real KITTI labels, the page in headless Chromium."""

import json
import shutil
import subprocess

import numpy as np
import pytest
from conftest import cli
from PIL import Image

from ssda_core.evaluation.judgement import auroc


def test_auroc_exact():
    assert auroc(np.array([0.9, 0.8, 0.3, 0.1]), np.array([True, True, False, False])) == 1.0
    assert auroc(np.array([0.1, 0.9]), np.array([True, False])) == 0.0
    assert auroc(np.array([0.5, 0.5]), np.array([True, False])) == 0.5


@pytest.fixture(scope="module")
def kitti_report(tmp_path_factory, kitti_root):
    out = tmp_path_factory.mktemp("report") / "report.html"
    r = cli("report", kitti_root, "--detections", "pointrcnn", "--split", "1,6", "--out", out, "--json")
    assert r.returncode == 0, r.stderr
    return out, json.loads(r.stdout)


def test_report_numbers(kitti_report):
    _, numbers = kitti_report
    assert set(numbers) >= {"Car", "all"}
    a = numbers["all"]
    assert set(a) == {"mean_conf_correct", "mean_conf_incorrect", "auroc", "n_correct", "n_incorrect", "kinds",
                      "association_errors", "carried_false_positives", "missed"}
    assert a["n_correct"] > 1000 and a["n_incorrect"] > 10
    # Confidence separates: correct associations are more confident on average.
    assert a["mean_conf_correct"] > a["mean_conf_incorrect"] and a["auroc"] > 0.5
    # Every association judged into one kind: the incorrect ones are the three error kinds.
    k = a["kinds"]
    assert k["correct"] == a["n_correct"] and k["id_switch"] + k["truth_to_fp"] + k["fp_to_fp"] == a["n_incorrect"]
    assert a["association_errors"]["n"] == k["id_switch"] + k["truth_to_fp"]
    assert a["carried_false_positives"]["n"] == k["fp_to_fp"] and a["missed"] >= 0
    # On PointRCNN most incorrect ones are false positives carried on (issue #20's finding).
    assert k["fp_to_fp"] > k["id_switch"] + k["truth_to_fp"]
    # The page defines its terms and shows the judgement and both separations.
    page = kitti_report[0].read_text()
    for text in ("<b>AC</b>:", "<b>CAC</b>", "<b>AUROC</b>:", "object <b>-1</b>", "Every association judged",
                 "false positives carried on", "association errors", "CAC k=10", "Most confident association errors",
                 "share of its group (log)", "fraction correct, 0 to 1", "confidence (AC)"):
        assert text in page, text


def test_report_renders_in_headless_chromium(kitti_report, tmp_path):
    chromium = shutil.which("chromium")
    if chromium is None:
        pytest.skip("Debian's chromium is not installed (make test installs it as root)")
    page, _ = kitti_report
    flags = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
             "--disable-background-networking", "--disable-component-update", "--disable-sync",
             f"--user-data-dir={tmp_path / 'profile'}"]
    dom = subprocess.run([chromium, *flags, "--dump-dom", page.as_uri()], capture_output=True, text=True, timeout=120)
    assert dom.returncode == 0, dom.stderr[-2000:]
    expected = ["ac-Car", "ac-all", "cac-1", "cac-2", "cac-5", "cac-10", "reliability-Car", "reliability-all"]
    for figure in expected:
        assert f'data-figure="{figure}"' in dom.stdout, figure
    assert dom.stdout.count("<rect") > 100  # the histogram bars made it into the DOM
    # Ticks on every axis: the log histograms' four decades and six x ticks, the reliability
    # diagrams' five on each axis.
    histograms = dom.stdout.count('data-figure="ac-') + dom.stdout.count('data-figure="cac-')
    diagrams = dom.stdout.count('data-figure="reliability-')
    assert histograms >= 6 and diagrams >= 2
    assert dom.stdout.count('class="ytick"') == 4 * histograms + 5 * diagrams
    assert dom.stdout.count('class="xtick"') == 6 * histograms + 5 * diagrams
    shot = tmp_path / "page.png"
    r = subprocess.run([chromium, *flags, "--window-size=1200,1600", f"--screenshot={shot}", page.as_uri()],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and shot.is_file(), r.stderr[-2000:]
    img = np.asarray(Image.open(shot).convert("RGB")).astype(int)
    green = (img[..., 1] > 120) & (img[..., 0] < 90) & (img[..., 2] < 120)
    red = (img[..., 0] > 170) & (img[..., 1] < 110) & (img[..., 2] < 100)
    assert green.sum() > 200 and red.sum() > 200  # correct / incorrect bars drawn


def test_the_confident_errors_are_different_cases_whose_commands_run(kitti_report, tmp_path):
    """Issue 30: the table's rows are distinct tracks, at most 3 per sequence (it showed 15 ties
    at AC 1.000), and each row's command pastes and runs: the first one's recording logs the
    row's frame in its errors panel."""
    import html
    import re
    import shlex

    from conftest import cli_in_process
    from rerun.chunk import RrdReader

    from ssda_viz import recording as R

    page = kitti_report[0].read_text()
    table = page.split("Most confident association errors")[1]
    rows = re.findall(r"<tr><td>([0-9.]+)</td><td>[^<]*</td><td>\w+</td><td>(\d+)</td><td>(\d+)</td><td>(\d+)</td>", table)
    commands = [html.unescape(c) for c in re.findall(r"<code>(ssda-viz sequence [^<]*)</code>", table)]
    assert len(rows) == len(commands) >= 3
    assert len({(s, t) for _, s, _, t in rows}) == len(rows)
    assert max(sum(1 for _, s, _, _ in rows if s == seq) for seq in {s for _, s, _, _ in rows}) <= 3
    args = shlex.split(commands[0])[1:]
    code, out, err = cli_in_process(*args, "--out", tmp_path / "e.rrd", "--json")
    assert code == 0, err
    frame = int(rows[0][2])
    store = RrdReader(tmp_path / "e.rrd").store()
    logged = [f for chunk in store.stream().filter(content=f"/{R.PATH_ERROR_LOG}", components="TextLog:text")
              for f, texts in zip(chunk.to_record_batch().column("frame").to_pylist(),
                                  chunk.to_record_batch().column("TextLog:text").to_pylist())
              if any(t.startswith(f"frame {frame} ") for t in texts)]
    assert logged == [frame]
