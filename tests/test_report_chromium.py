"""The HTML validation report renders in headless Chromium and every image in it loads.

The report carries a tiny inline script that, after the page's load event, writes the number
of ``<img>`` elements with ``naturalWidth > 0`` into ``#img-status``; ``--dump-dom`` prints the
DOM after load, so the count says whether each embedded PNG decoded. Skipped when Chromium is
not installed, except under ``CI=true`` (.ci/run sets it and installs Debian's package): there
a missing or non-starting browser fails the tests, so the report is always checked in CI.
"""
from __future__ import annotations

import os
import re
import shutil
import subprocess
import tempfile
from pathlib import Path

import pytest

DATA = Path(__file__).resolve().parent / "data"
CHROMIUM = next((shutil.which(n) for n in ("chromium", "chromium-browser", "google-chrome") if shutil.which(n)), None)

IN_CI = os.environ.get("CI", "").lower() in ("1", "true", "yes")


@pytest.fixture(scope="module", autouse=True)
def browser():
    """Chromium, started once headless; skip without it, but fail under CI=true."""
    if CHROMIUM is None:
        if IN_CI:
            pytest.fail("CI=true but no chromium / chromium-browser / google-chrome on PATH "
                        "(.ci/run installs Debian's chromium)")
        pytest.skip("chromium is not installed")
    res = _chromium("--dump-dom", "about:blank", timeout=60)
    if res.returncode != 0:
        msg = f"{CHROMIUM} does not start headless (exit {res.returncode}): {res.stderr[-1000:]}"
        if IN_CI:
            pytest.fail(msg)
        pytest.skip(msg)
    return CHROMIUM


def _chromium(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    with tempfile.TemporaryDirectory() as profile:
        cmd = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
               "--disable-background-networking", "--disable-component-update", "--disable-sync",
               f"--user-data-dir={profile}", *args]
        return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, check=False)


@pytest.fixture(scope="module")
def report_html(tmp_path_factory) -> tuple[Path, dict]:
    from gp_data.analysis.validate import validate_dataset
    from gp_data.dataset.build import build_dataset

    tmp = tmp_path_factory.mktemp("report")
    build_dataset(DATA, tmp / "ds", progress=False)
    html = tmp / "report.html"
    report = validate_dataset(tmp / "ds", sample=0, html=html, progress=False, thumbnails=4)
    return html, report


def test_every_image_loads(report_html):
    html, report = report_html
    n_img = len(re.findall(r"<img\b", html.read_text()))
    n_garments = report["geometry"]["garments"]
    # status + >= 5 histograms + random and worst thumbnails (4 each, or fewer garments)
    assert n_img >= 1 + 5 + 2 * min(4, n_garments)
    res = _chromium("--dump-dom", html.resolve().as_uri())
    assert res.returncode == 0, res.stderr[-2000:]
    m = re.search(r'id="img-status"[^>]*data-loaded="(-?\d+)"[^>]*data-total="(-?\d+)"', res.stdout)
    if m is None:  # attribute order as serialised by this Chromium version
        m2 = re.search(r'<span[^>]*id="img-status"[^>]*>', res.stdout)
        assert m2, "status element missing from the dumped DOM"
        tag = m2.group(0)
        loaded = int(re.search(r'data-loaded="(-?\d+)"', tag).group(1))
        total = int(re.search(r'data-total="(-?\d+)"', tag).group(1))
    else:
        loaded, total = int(m.group(1)), int(m.group(2))
    assert total == n_img, "the load handler did not run"
    assert loaded == total


def test_screenshot_renders(report_html, tmp_path):
    import numpy as np
    from PIL import Image

    html, _ = report_html
    png = tmp_path / "shot.png"
    res = _chromium(f"--screenshot={png}", "--window-size=1400,3000", "--hide-scrollbars", html.resolve().as_uri())
    assert res.returncode == 0 and png.is_file(), res.stderr[-2000:]
    im = np.asarray(Image.open(png).convert("RGB"), dtype=np.float64)
    assert im.shape == (3000, 1400, 3)
    # not a blank page: the dark header band and plenty of non-background content
    assert im[:40].mean() < 80
    assert im.std() > 20
