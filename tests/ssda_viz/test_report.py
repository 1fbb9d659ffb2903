"""The confidence report: numbers on real KITTI labels, the page in headless Chromium."""

import json
import shutil
import subprocess

import numpy as np
import pytest
from conftest import run_cli
from PIL import Image

from ssda_core.evaluation.judgement import auroc


def test_auroc_exact():
    assert auroc(np.array([0.9, 0.8, 0.3, 0.1]), np.array([True, True, False, False])) == 1.0
    assert auroc(np.array([0.1, 0.9]), np.array([True, False])) == 0.0
    assert auroc(np.array([0.5, 0.5]), np.array([True, False])) == 0.5


@pytest.fixture(scope="module")
def kitti_report(tmp_path_factory, kitti_root):
    out = tmp_path_factory.mktemp("report") / "report.html"
    r = run_cli("report", kitti_root, "--detections", "pointrcnn", "--split", "1,6", "--out", out, "--json")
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
                 "share of its group", "fraction correct, 0 to 1", "confidence (AC)"):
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
    shot = tmp_path / "page.png"
    r = subprocess.run([chromium, *flags, "--window-size=1200,1600", f"--screenshot={shot}", page.as_uri()],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and shot.is_file(), r.stderr[-2000:]
    img = np.asarray(Image.open(shot).convert("RGB")).astype(int)
    green = (img[..., 1] > 120) & (img[..., 0] < 90) & (img[..., 2] < 120)
    red = (img[..., 0] > 170) & (img[..., 1] < 110) & (img[..., 2] < 100)
    assert green.sum() > 200 and red.sum() > 200  # correct / incorrect bars drawn
