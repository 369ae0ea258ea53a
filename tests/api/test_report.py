"""The dashboard's job page as a standalone report.html, from a finished job's files alone
(job.json, windows.json, stats/*.json): what `hiviz render` and the farm's finish step can write."""

from __future__ import annotations

import io
import json
import zipfile

from playwright.sync_api import expect

from tests.api.conftest import ARTIFACTS
from tests.api.test_browser import browser  # noqa: F401 - the module's browser fixture
from worker.report.figures import render_report


def report_inputs(finished_job, folder):
    """The finished job's archive unpacked into `folder`: its record, windows.json and stats."""
    client, job = finished_job
    archive = client.get(f"/v1/jobs/{job['id']}/archive.zip").content
    zipfile.ZipFile(io.BytesIO(archive)).extractall(folder)
    record = json.loads((folder / "job.json").read_text())
    windows = json.loads((folder / "windows.json").read_text())
    stats = [json.loads(p.read_text()) for p in sorted((folder / "stats").glob("*.json"))]
    return record, windows, stats


def test_report_from_output_folder(finished_job, tmp_path, browser):  # noqa: F811
    record, windows, stats = report_inputs(finished_job, tmp_path)
    html = render_report(record, windows, stats)
    assert "/static/" not in html and "http" not in html.split("<body", 1)[1].split("<script", 1)[0]
    report = tmp_path / "report.html"
    report.write_text(html)

    page = browser.new_page(viewport={"width": 1280, "height": 900})
    page.goto(report.as_uri())
    expect(page.locator("#heatmap rect.cell")).to_have_count(4)
    page.click("#strip .frame[data-frame='3']")
    expect(page.locator("#heatmap")).to_have_attribute("data-frame", "3")
    shown = page.eval_on_selector_all(
        "#heatmap rect.cell", "cs => Object.fromEntries(cs.map(c => [c.dataset.window, c.dataset.ms]))")
    expected = {str(w["window"]): w["render_ms"] for w in windows["windows"] if w["frame"] == 3}
    assert {k: float(v) for k, v in shown.items()} == expected
    assert page.evaluate("document.querySelector('#strip .frame img').naturalWidth") == 64
    assert page.locator("#controls").count() == 0  # nothing to control in a report
    page.screenshot(path=str(ARTIFACTS / "report-1280.png"), full_page=True)
    page.close()


def test_report_names_only_the_settings_its_algorithm_uses(finished_job, tmp_path):
    """The facts line: temporal coherence is hzb's alone (seed 2.3; tiling and zbuffer ignore the
    flag), and a filter applies only when there are several samples to filter."""
    record, windows, stats = report_inputs(finished_job, tmp_path)

    def facts(**spec) -> str:
        html = render_report({**record, "spec": {**record["spec"], **spec}}, windows, stats)
        return html.split("<td>windows</td>", 1)[1].split("</tr>", 1)[0]

    assert "temporal coherence off; point sampled" in facts(algorithm="hzb", samples=1, temporal=False)
    assert "temporal coherence on; filter box" in facts(algorithm="hzb", samples=16, temporal=True)
    tiled = facts(algorithm="tiling", samples=64, filter="cosine-hump", temporal=True)
    assert "temporal" not in tiled and "filter cosine-hump" in tiled
    assert "temporal" not in facts(algorithm="zbuffer", samples=1) and "point sampled" in facts(algorithm="zbuffer", samples=1)
