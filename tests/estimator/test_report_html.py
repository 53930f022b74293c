"""report.html from a report folder: its tables, embedded or linked images, and that it renders in headless
Chromium without script errors, with every image decoded and the recordings sortable."""

from __future__ import annotations

import html
import json
import re
import shutil
import subprocess
from pathlib import Path

import cv2
import numpy as np
import pytest

from armsight.estimator.evaluation.metrics import FIGURES, PERCENT_FIGURES
from armsight.estimator.evaluation.report_html import write_html_report

PAPER = {"full": {"mask_pixel_accuracy": 0.98, "joint_error_median_cm": 2.46},
         "transfer": {"mask_pixel_accuracy": 0.973, "joint_error_median_cm": 2.87}}
# recording -> (joint median cm, mask IoU); names sort alphabetically as b, c, "<a&b>"
RECORDINGS = {"b_site/session": (5.0, 0.9), "<a&b> site/session": (12.5, 0.7), "c_site/session": (8.0, 0.8)}
OVERLAYS_PER_RECORDING = 2


def _entry(v: float) -> dict:
    return {"median": v, "ci95": [0.8 * v, 1.2 * v]}


def _figures(joint: float, iou: float) -> dict:
    return {"images": 2, "mask_iou": iou, "mask_pixel_accuracy": 0.95, "type_accuracy": 1.0,
            "joint_error_median_cm": joint, "base_error_median_cm": joint + 1.0, "add_auc_0_10cm": 0.1,
            "keypoint_error_median_px": 4.0}


def _block(scale: float) -> dict:
    per = [{"recording": r, "images": 2, "model": _figures(j * scale, i), "baseline": {}}
           for r, (j, i) in RECORDINGS.items()]
    return {"per_recording": per, "ms_per_image_median": 20.0,
            "across_recordings": {"recordings": 3, "resamples": 50,
                                  "model": {k: _entry(8.0 * scale if k == "joint_error_median_cm" else v)
                                            for k, v in _figures(1, 0.8).items() if k != "images"}}}


def _png(path: Path, w: int, h: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    img = np.zeros((h, w, 3), np.uint8)
    img[:] = rng.integers(40, 200, 3)
    cv2.circle(img, (w // 2, h // 2), min(w, h) // 4, (0, 0, 255), 3)
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), img)


def make_report(folder: Path) -> dict:
    """A report folder as evaluate writes one: metrics.json, the two plots, two overlays per recording."""
    per_image, k = [], 0
    for r in RECORDINGS:
        for j in range(OVERLAYS_PER_RECORDING):
            sample = f"session/{k:06d}"
            per_image.append({"id": sample, "recording": r, "add_mm": 50.0 + k, "base_error_cm": 3.0, "mask_iou": 0.8})
            _png(folder / "overlays" / f"{k:05d}_{sample.replace('/', '_')}.png", 320, 240, k)
            k += 1
    metrics = {"run": "runs/x", "datasets": ["d1"], "images": 6, "input_size": [256, 212], "device": "cpu",
               "arch": "keypoint", "protocol": "held-out recordings",
               "protocol_detail": {"evaluated_recordings": list(RECORDINGS)},
               "baseline": {"source": "training mean", "majority_robot": "ur5"},
               "per_recording": [{"recording": r, "camera_model": "512x424 fx365", "images": 2,
                                  "model": _figures(j, i), "baseline": _figures(40.0, 0.2)}
                                 for r, (j, i) in RECORDINGS.items()],
               "across_recordings": {**_block(1.0)["across_recordings"],
                                     "baseline": {"joint_error_median_cm": _entry(40.0)}},
               "pipeline": {"kinematic_fit": _block(0.9), "with_joint_readings_recording": {
                   **_block(0.5), "recording_poses": [{"recording": r, "ok": True, "translation_error_cm": 1.5,
                                                      "rotation_error_deg": 0.4, "verdict": "good"}
                                                     for r in RECORDINGS]}},
               "with_joint_readings": _block(0.6), "per_image": per_image,
               "forward_ms_per_image": {"batch_1": 3.0, "batch_32": 1.0}}
    (folder / "metrics.json").write_text(json.dumps(metrics))
    _png(folder / "error_cdf.png", 660, 418, 100)
    _png(folder / "per_joint_error.png", 770, 385, 101)
    return metrics


@pytest.fixture
def report(tmp_path) -> Path:
    folder = tmp_path / "report"
    make_report(folder)
    write_html_report(folder / "report.html", labels=FIGURES, percent=PERCENT_FIGURES, paper=PAPER)
    return folder


def test_page_has_the_headline_the_sorted_recordings_and_only_embedded_images(report):
    page = (report / "report.html").read_text()
    assert not list(report.glob(".report.html.tmp-*"))                 # written atomically
    # the recordings worst joint median first, the name escaped
    rows = re.findall(r'<tr data-recording="([^"]*)"', page)
    assert rows == ["&lt;a&amp;b&gt; site/session", "c_site/session", "b_site/session"]
    assert "<a&b>" not in page
    # the headline: the paper's figures beside the baseline's and the model's, with intervals
    headline = page.split('id="headline"')[1].split("</table>")[0]
    for text in ("paper: full training (UR)", "paper: transfer (iiwa)", "2.46", "2.87", "98.0 %",
                 "baseline: training mean", "40.00", "pipeline: kinematic fit", "[6.40, 9.60]"):
        assert text in headline, text
    # nothing fetched: every image a data URI, no external script or style
    sources = re.findall(r'<img[^>]* src="([^"]*)"', page)
    assert len(sources) == 2 + OVERLAYS_PER_RECORDING * len(RECORDINGS)
    assert all(s.startswith("data:image/png;base64,") for s in sources)
    assert not re.search(r'(src|href)="(https?:)?//', page) and "<link" not in page
    # each recording's overlays one click away: its row links to its own <details>
    links = re.findall(r'<tr data-recording="([^"]*)">.*?href="#(overlays-\d+)">(\d+) overlays</a>', page)
    assert [n for n, _, _ in links] == rows and all(c == str(OVERLAYS_PER_RECORDING) for *_, c in links)
    for name, anchor, _ in links:
        details = page.split(f'<details id="{anchor}"><summary>')[1].split("</details>")[0]
        assert details.startswith(f"{name}: 2 overlays") and details.count("<img") == OVERLAYS_PER_RECORDING
    assert "Camera pose per recording" in page and "1.50" in page


def test_overlays_over_the_budget_are_linked_as_the_files_beside_the_page(tmp_path):
    folder = tmp_path / "report"
    make_report(folder)
    one = (folder / "overlays" / "00000_session_000000.png").stat().st_size
    write_html_report(tmp_path / "report.html", folder, embed_bytes=2 * one + 10)
    page = (tmp_path / "report.html").read_text()
    sources = re.findall(r'<img[^>]* src="([^"]*)"', page)
    linked = [s for s in sources if not s.startswith("data:")]
    assert len(linked) == OVERLAYS_PER_RECORDING * len(RECORDINGS) - 2
    assert all(s.startswith("report/overlays/") and (tmp_path / s).is_file() for s in linked)
    assert f"{len(linked)} overlay(s) linked as files" in page


CHROMIUM = shutil.which("chromium")
# clicks the recording column's header once (ascending) and writes the row order into the page
SORT_CHECK = ("<script>window.addEventListener('load', function () {"
              "document.querySelector('#recordings th').click();"
              "document.documentElement.setAttribute('data-sorted', Array.prototype.map.call("
              "document.querySelectorAll('#recordings tbody tr'), function (r) { return r.children[0].textContent; })"
              ".join('|')); });</script></body>")


def _chromium(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([CHROMIUM, "--headless=new", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
                           "--virtual-time-budget=10000", *args], capture_output=True, text=True, timeout=120)


@pytest.mark.skipif(CHROMIUM is None, reason="no browser: install Debian's chromium (apt-get install chromium; "
                                             "scripts/setup.sh does) to render report.html")
def test_report_renders_in_headless_chromium_with_every_image_and_the_table(report):
    page = report / "report.html"
    checked = report / "checked.html"
    checked.write_text(page.read_text().replace("</body>", SORT_CHECK))
    dom = _chromium("--dump-dom", checked.as_uri() + "#open-all").stdout
    root = {k: html.unescape(v) for k, v in re.findall(r'([\w-]+)="([^"]*)"', re.search(r"<html[^>]*>", dom)[0])}
    assert root.get("data-ready") == "1" and "data-js-error" not in root, root
    images = 2 + OVERLAYS_PER_RECORDING * len(RECORDINGS)
    assert root.get("data-images-ok") == str(images) and root.get("data-images-broken") == "0", root
    assert dom.count("<tr data-recording=") == len(RECORDINGS)
    assert root.get("data-sorted") == "<a&b> site/session|b_site/session|c_site/session", root
    shot = report / "screenshot.png"
    _chromium(f"--screenshot={shot}", "--window-size=1280,1600", page.as_uri())
    img = cv2.imread(str(shot))
    assert img is not None and img.shape[:2] == (1600, 1280)
    ink = (img.min(axis=2) < 200).mean()                # text, table lines, the plots: not a blank page
    assert 0.02 < ink < 0.9 and img.std() > 20
