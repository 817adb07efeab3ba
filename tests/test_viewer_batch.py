"""The batch report: the per-job comparison table from the jobs' records, the links to each job's
3-D view, and in Chromium a click from the batch page to a track job's view that becomes ready."""

from __future__ import annotations

import json

import pytest

from femtools.batch.options import BatchOptions
from femtools.batch.report import comparison_row, job_report_link
from femtools.batch.stage import batch_stage
from tests import browser_util as bu


@pytest.fixture(scope="module")
def batch(small_build, small_frames, tmp_path_factory):
    """A serial batch of one track job, one fit job and one job that fails (no such sequence)."""
    root = tmp_path_factory.mktemp("batch_view")
    manifest = root / "jobs.json"
    seq = small_frames / "seq_000"
    manifest.write_text(json.dumps({"jobs": [
        {"id": "t1", "kind": "track", "sequence": str(seq)},
        {"id": "f1", "kind": "fit", "frame": str(seq)},
        {"id": "gone", "kind": "track", "sequence": str(root / "missing")},
    ]}))
    out = root / "out"
    result = batch_stage(small_build, manifest, out, BatchOptions(engine="serial"))
    return out, result


def test_the_comparison_table_holds_the_jobs_figures(batch):
    out, result = batch
    rows = {r.id: comparison_row(r) for r in result.records}
    track = json.loads((out / "jobs" / "t1" / "track.json").read_text())["summary"]
    assert rows["t1"]["status"] == "done" and rows["t1"]["result"] == track["status"]
    assert rows["t1"]["landmark RMS px"] == pytest.approx(track["landmark_rms_px_median"])
    assert rows["t1"]["depth RMS mm"] == pytest.approx(track["depth_rms_mm_median"])
    assert rows["t1"]["fps"] == pytest.approx(track["fps"]) and rows["t1"]["frames"] == track["frames"]
    fit = json.loads((out / "jobs" / "f1" / "fit.json").read_text())
    f1 = next(r for r in result.records if r.id == "f1")
    assert rows["f1"]["landmark RMS px"] == pytest.approx(f1.summary["landmark_rms_px"])
    assert rows["f1"]["fps"] == pytest.approx(1.0 / f1.summary["seconds"]) and fit["status"] == rows["f1"]["result"]
    assert rows["gone"]["status"] == "failed" and rows["gone"]["landmark RMS px"] is None and rows["gone"]["fps"] is None
    report = json.loads((out / "report" / "report.json").read_text())
    table = next(b for b in report["blocks"] if b["type"] == "table" and b["caption"].startswith("Per job"))
    assert [r["job"] for r in table["rows"]] == ["t1", "f1", "gone"]


def test_each_job_links_to_its_own_view(batch):
    out, _ = batch
    href, text = job_report_link(out, "t1")
    assert href == "../jobs/t1/qa/index.html#viewer-track" and "3-D view" in text
    assert job_report_link(out, "f1")[0] == "../jobs/f1/qa/index.html#viewer-fit"  # the fit report's view
    assert job_report_link(out, "gone") is None
    page = (out / "report" / "index.html").read_text()
    assert 'href="../jobs/t1/qa/index.html#viewer-track"' in page
    assert (out / "report" / "index.html").stat().st_size < 100_000  # the views stay in the jobs' reports
    assert not (out / "report" / "viewer").exists()


@pytest.mark.browser
def test_a_click_on_the_batch_page_reaches_a_ready_view(browser, batch):
    out, _ = batch
    page, log = bu.open_page(browser, out / "report" / "index.html")
    try:
        with page.expect_navigation():
            page.click('a[href="../jobs/t1/qa/index.html#viewer-track"]')
        assert page.url.endswith("/jobs/t1/qa/index.html#viewer-track")
        assert bu.wait_ready(page, "track") > 0
        assert bu.not_blank(bu.canvas_pixels(page, "track"))
        assert log.errors == [], log.errors
    finally:
        page.close()
