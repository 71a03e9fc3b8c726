"""Campaign report: built from a real campaign run, opened in headless Chromium (screenshot + console)."""

from __future__ import annotations

import os
import re
import signal
import subprocess
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from test_batch import tiny_analyze, write_store

from phenorig.analysis.batch import run_campaign
from phenorig.analysis.report import ReportError, build_reports
from phenorig.cli import main

CHROMIUM = Path("/usr/bin/chromium")
needs_chromium = pytest.mark.skipif(not CHROMIUM.exists(), reason="/usr/bin/chromium absent; `apt-get install chromium` (make test does)")


def render(page: Path, tmp: Path, height: int = 2400) -> tuple[np.ndarray, list[str]]:
    """Screenshot of ``page`` in headless Chromium and the console messages it logged."""
    import cv2

    shot = tmp / f"{page.stem}.png"
    cmd = [str(CHROMIUM), "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
           "--disable-background-networking", "--disable-component-update", "--disable-sync", "--hide-scrollbars",
           f"--user-data-dir={tmp / 'chromium-profile'}", f"--screenshot={shot}", f"--window-size=1280,{height}",
           "--enable-logging=stderr", "--v=0", page.resolve().as_uri()]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True, text=True)
    try:
        _out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(5)
    assert shot.exists(), f"chromium wrote no screenshot (rc {proc.returncode}):\n{err[-2000:]}"
    console = [ln for ln in err.splitlines() if ":CONSOLE" in ln or "Uncaught" in ln]
    return cv2.imread(str(shot)), console


@pytest.fixture(scope="module")
def campaign_out(tmp_path_factory: pytest.TempPathFactory) -> Path:
    tmp = tmp_path_factory.mktemp("report")
    root = tmp / "greenhouse"
    write_store(root / "A1_d0.zarr", "A1", campaign="greenhouse", start_utc="2026-05-01T09:00:00+00:00", height_m=0.30, reconnects=2, drops=4)
    write_store(root / "A2_d0.zarr", "A2", campaign="greenhouse", start_utc="2026-05-01T09:10:00+00:00", height_m=0.36)
    write_store(root / "A3_d0.zarr", "A3", campaign="greenhouse", start_utc="2026-05-01T09:20:00+00:00", height_m=0.25)
    write_store(root / "A1_d4.zarr", "A1", campaign="greenhouse", start_utc="2026-05-05T09:00:00+00:00", height_m=0.41)
    write_store(root / "A2_d4.zarr", "A2", campaign="greenhouse", start_utc="2026-05-05T09:10:00+00:00", height_m=0.47)
    write_store(root / "B9_d4.zarr", "B9", campaign="greenhouse", start_utc="2026-05-05T09:20:00+00:00", fail=True)
    out = tmp / "out"
    res = run_campaign([str(root)], out, workers=2, analyze=tiny_analyze, progress=False, processes=False)
    assert res.count("ok") == 5 and res.count("failed") == 1
    manual = pd.DataFrame({"plant_id": ["A1", "A2", "A3"], "date": ["2026-05-05", "2026-05-05", "2026-05-01"],
                           "height_m": [0.405, 0.478, 0.247], "fresh_biomass_g": [300.0, 420.0, 120.0]})
    manual.to_csv(tmp / "manual.csv", index=False)
    return out


def test_report_content_is_self_contained(campaign_out: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["report", str(campaign_out), "--manual", str(campaign_out.parent / "manual.csv")]) == 0
    page = Path(capsys.readouterr().out.strip())
    assert page == campaign_out / "greenhouse" / "report.html"
    text = page.read_text()
    # self-contained: no external URL, no script, images inline
    assert not re.search(r"""(src|href)\s*=\s*["']?(https?:|//|file:)""", text)
    assert "url(http" not in text and "<script" not in text.lower()
    assert text.count('src="data:image/png;base64,') >= 5 + 1 + 1  # previews + growth plots + regression
    for needle in ("Recording health", "2 reconnects", "4 drops", "queue full", "B9_d4", "could not be segmented",
                   "Per-plant previews", "Validation against manual measurements", "regression: height_m".replace("regression: ", ""),
                   "truth passthrough", "Biomass (seed 002 Fig. 13)", "agr_per_day"):
        assert needle in text, needle
    growth = pd.read_csv(campaign_out / "greenhouse" / "growth" / "growth.csv")
    a1 = growth[(growth["plant_id"] == "A1") & (growth["trait"] == "height_m")].iloc[0]
    assert a1["agr_per_day"] == pytest.approx((0.41 - 0.30) / 4) and a1["n_sessions"] == 2
    stats = pd.read_csv(campaign_out / "greenhouse" / "validation" / "stats.csv").set_index("trait")
    assert stats.loc["height_m", "n"] == 3  # each manual row matched the session of its date


def test_report_errors(tmp_path: Path) -> None:
    with pytest.raises(ReportError, match="no campaign output"):
        build_reports(tmp_path)
    assert main(["report", str(tmp_path)]) == 1


@needs_chromium
@pytest.mark.timeout(90)
def test_report_renders_in_chromium(campaign_out: Path, tmp_path: Path) -> None:
    pages = build_reports(campaign_out)
    img, console = render(pages[0], tmp_path)
    assert console == [], f"console messages: {console}"
    assert img.shape[:2] == (2400, 1280)
    gray = img.mean(axis=2)
    assert gray.std() > 20 and (gray < 200).mean() > 0.02  # text, tables and plots, not a blank page
    b, g, r = img[20, 20].astype(int)
    assert g > r and g > b and g < 120  # the dark green header was painted
    # the console check itself catches a broken page
    bad = tmp_path / "bad.html"
    bad.write_text("<html><body><h1>x</h1><script>undefinedFunction()</script></body></html>")
    _img, console = render(bad, tmp_path, height=300)
    assert any("undefinedFunction" in ln for ln in console)
