"""pipelines.qa on the tiny fake site: the report's numbers, its PNGs, and a headless-Chromium load check."""
from __future__ import annotations

import json
import re
import shutil
import subprocess
import tempfile

import pytest
from fixtures.fake_site import disc_detector, fake_ortho_builder, make_fake_site

from pipelines.map import build_site_catalog
from pipelines.qa import build_qa_report, main
from pipelines.stages import StageError

CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync",
                  "--allow-file-access-from-files", "--virtual-time-budget=10000", "--dump-dom"]


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    root = tmp_path_factory.mktemp("qa")
    toml = make_fake_site(root, seed=2)
    build_site_catalog(toml, root / "build", detector=disc_detector, ortho_builder=fake_ortho_builder)
    return build_qa_report(toml, root / "build", detector=disc_detector), toml, root


def test_report_numbers_and_images(report):
    index, _, _ = report
    numbers = json.loads((index.parent / "numbers.json").read_text())
    assert numbers["craters"] == 40 and numbers["truth f1"] > 0.95
    assert numbers["median position error m"] < 0.3
    # the calibrated sigma_xy_m of every source is reported against its centre errors
    calibration = [v for k, v in numbers.items() if k.startswith("position error / sigma_xy rms")]
    assert calibration and all(0.0 < v < 5.0 for v in calibration)
    assert 0.1 < numbers["ortho coverage fraction"] < 0.25  # an 80 m square of a 200 m site
    images = re.findall(r'<img src="([^"]+)"', index.read_text())
    assert {"overlay_orbital.png", "overlay_ortho_crop.png", "sfd.png", "rplot.png", "scores.png", "errors.png",
            "agreement.png", "coverage.png", "tiles.png", "sigma_calibration.png"} <= set(images)
    for name in images:
        assert (index.parent / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_report_is_a_skipped_stage_when_up_to_date(report):
    index, toml, root = report
    before = index.stat().st_mtime_ns
    assert build_qa_report(toml, root / "build", detector=disc_detector) == index
    assert index.stat().st_mtime_ns == before


def test_qa_before_map_fails_naming_the_stage(tmp_path, capsys):
    toml = make_fake_site(tmp_path, seed=3)
    with pytest.raises(StageError, match="stage 'qa' failed.*upstream stage 'site'"):
        build_qa_report(toml, tmp_path / "build", detector=disc_detector)
    assert main(["--site", str(toml), "--build-root", str(tmp_path / "build")]) == 1
    assert "stage 'qa' failed" in capsys.readouterr().err


def test_every_image_loads_in_headless_chromium(report):
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        pytest.skip("chromium not installed (apt-get install chromium)")
    index = report[0]
    probe = index.with_name("probe.html")  # the report plus a script that lists image load states in the title
    probe.write_text(index.read_text().replace(
        "</body>", "<script>window.addEventListener('load', () => { document.title = 'loaded:' + "
                   "[...document.images].map(i => i.complete && i.naturalWidth > 0 ? 1 : 0).join(''); });"
                   "</script></body>"))
    with tempfile.TemporaryDirectory() as profile:
        dom = subprocess.run([chromium, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", probe.as_uri()],
                             capture_output=True, text=True, timeout=120).stdout
    probe.unlink()
    title = re.search(r"<title>loaded:([01]*)</title>", dom)
    assert title is not None, dom[:500]
    assert len(title.group(1)) >= 9 and set(title.group(1)) == {"1"}
