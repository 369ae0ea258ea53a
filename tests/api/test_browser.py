"""The dashboard in a real browser (headless Chromium through Playwright): log in, open a
finished job and check its heatmap against windows.json, follow a live job to its end through
the event stream, and look right at 1280 px and on a phone. Screenshots go to tests/artifacts/."""

from __future__ import annotations

import pytest
from playwright.sync_api import expect, sync_playwright

from tests.api.conftest import ARTIFACTS, wait_job

CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run"]
GRID_JOB = {"scene": "office:1", "width": 192, "height": 128, "window": 32, "frames": [0, 5],
            "chunk": 3}  # 6 x 4 windows per frame


@pytest.fixture(scope="module")
def browser():
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path="/usr/bin/chromium", headless=True,
                              args=CHROMIUM_ARGS)
        yield b
        b.close()


def _login(page, api, token: str) -> None:
    page.goto(api.url + "/")
    expect(page).to_have_url(api.url + "/login?next=/")
    page.fill("#token", token)
    page.click("button[type=submit]")
    expect(page.locator("h2")).to_contain_text("Jobs")


def _records(client, job_id: str, frame: int) -> dict[int, float]:
    windows = client.get(f"/v1/jobs/{job_id}/windows.json").json()["windows"]
    return {w["window"]: w["render_ms"] for w in windows if w["frame"] == frame}


def _heatmap_ms(page) -> dict[int, float]:
    return page.eval_on_selector_all(
        "#heatmap rect.cell",
        "cells => Object.fromEntries(cells.map(c => [c.dataset.window, c.dataset.ms]))")


def test_finished_job_heatmap_matches_windows_json(browser, api, tenant, workers):
    job = tenant.post("/v1/jobs", json=GRID_JOB).json()
    assert wait_job(tenant, job["id"])["state"] == "finished"
    page = browser.new_page(viewport={"width": 1280, "height": 900})
    _login(page, api, tenant.token)
    page.click(f"a[href='/jobs/{job['id']}']")
    expect(page.locator("#job-state")).to_have_text("finished")
    cells = page.locator("#heatmap rect.cell")
    expect(cells).to_have_count(24)
    for frame in (0, 4):
        if frame:
            page.click(f"#strip .frame[data-frame='{frame}']")
            expect(page.locator("#heatmap")).to_have_attribute("data-frame", str(frame))
            page.wait_for_function(
                "() => document.querySelectorAll('#heatmap rect.cell[data-worker]').length == 24")
        shown = _heatmap_ms(page)
        expected = _records(tenant, job["id"], frame)
        assert sorted(int(k) for k in shown) == sorted(expected)
        for window, ms in expected.items():
            assert float(shown[str(window)]) == pytest.approx(ms, rel=1e-9), window
    # Hovering a window shows its details.
    slowest = max(_records(tenant, job["id"], 4).items(), key=lambda kv: kv[1])[0]
    page.hover(f"#heatmap rect.cell[data-window='{slowest}']")
    tip = page.locator("#tip")
    expect(tip).to_be_visible()
    expect(tip).to_contain_text(f"window {slowest}")
    expect(tip).to_contain_text("primitives tiled")
    expect(tip).to_contain_text("apitest-w")
    assert page.locator("#strip .frame img").count() == 6
    assert page.locator(".chart svg polyline").count() >= 4
    assert page.locator(".timeline rect").count() == 24 * 6
    page.screenshot(path=str(ARTIFACTS / "dashboard-job-1280.png"), full_page=True)
    # By keyboard (no cell was reachable): the heatmap is one tab stop, arrows walk its windows.
    page.focus("#heatmap")
    page.keyboard.press("Escape")
    page.keyboard.press("ArrowRight")
    expect(tip).to_contain_text("window 0")
    page.keyboard.press("ArrowRight")
    page.keyboard.press("ArrowDown")
    expect(tip).to_contain_text("window 7")  # six windows a row

    phone = browser.new_page(viewport={"width": 390, "height": 844}, device_scale_factor=2,
                             is_mobile=True, has_touch=True)
    phone.context.add_cookies([{"name": "hiviz_token", "value": tenant.token,
                                "url": api.url}])
    phone.goto(f"{api.url}/jobs/{job['id']}")
    expect(phone.locator("#heatmap rect.cell")).to_have_count(24)
    overflow = phone.evaluate("document.scrollingElement.scrollWidth - window.innerWidth")
    assert overflow <= 1, f"the page scrolls sideways on a phone by {overflow} px"
    phone.tap(f"#heatmap rect.cell[data-window='{slowest}']")
    expect(phone.locator("#tip")).to_be_visible()
    phone.screenshot(path=str(ARTIFACTS / "dashboard-job-phone.png"), full_page=True)
    page.goto(api.url + "/")
    page.screenshot(path=str(ARTIFACTS / "dashboard-jobs-1280.png"))
    page.goto(api.url + "/workers")
    expect(page.locator("#workers tbody tr")).to_have_count(2)
    page.screenshot(path=str(ARTIFACTS / "dashboard-workers-1280.png"))
    page.close()
    phone.close()


def test_live_job_followed_through_sse(browser, api, tenant, workers):
    job = tenant.post("/v1/jobs", json={**GRID_JOB, "frames": [0, 11], "chunk": 2}).json()
    page = browser.new_page(viewport={"width": 1280, "height": 900})
    page.context.add_cookies([{"name": "hiviz_token", "value": tenant.token, "url": api.url}])
    page.goto(f"{api.url}/jobs/{job['id']}")
    page.wait_for_function("() => Number(document.body.dataset.eventsReceived || 0) > 0",
                           timeout=60_000)
    if page.locator("#job-state").inner_text() != "finished":
        page.screenshot(path=str(ARTIFACTS / "dashboard-live-1280.png"), full_page=True)
    expect(page.locator("#job-state")).to_have_text("finished", timeout=120_000)
    # After the end the page reloads itself with the finished job's figures.
    page.wait_for_function(
        "() => document.querySelectorAll('#heatmap rect.cell[data-worker]').length == 24",
        timeout=30_000)
    expect(page.locator("#windows-done")).to_have_text(str(24 * 12))
    page.screenshot(path=str(ARTIFACTS / "dashboard-live-finished-1280.png"), full_page=True)
    page.close()


def test_a_live_pages_figures_follow_the_frames_assembled(browser, api, tenant, workers):
    """The totals, the whole-shot heatmap, the charts and the timeline of a live job's page were
    those of the page's loading until the job ended. They now follow the assembled frames
    without reloading the page, and a heatmap holding the keyboard keeps it across a refresh.
    Then the job is paused part-way (not an end): the timeline must hold exactly the windows of
    the frames assembled."""
    from tests.api.conftest import wait_for

    job = tenant.post("/v1/jobs", json={**GRID_JOB, "frames": [0, 47], "chunk": 1}).json()
    url = f"/v1/jobs/{job['id']}"
    page = browser.new_page(viewport={"width": 1280, "height": 900})
    page.context.add_cookies([{"name": "hiviz_token", "value": tenant.token, "url": api.url}])
    page.goto(f"{api.url}/jobs/{job['id']}")
    page.evaluate("() => { window.hivizLoadedOnce = true; }")
    loaded_with = page.locator(".timeline rect").count()

    def refreshes() -> int:
        return int(page.evaluate("() => Number(document.body.dataset.figuresRefreshed || 0)"))
    page.wait_for_function("() => Number(document.body.dataset.figuresRefreshed || 0) >= 1", timeout=60_000)
    page.focus("#shot-heatmap")
    page.keyboard.press("ArrowRight")
    tip = page.locator("#tip")
    expect(tip).to_contain_text("window 0")
    before = refreshes()
    page.wait_for_function(f"() => Number(document.body.dataset.figuresRefreshed || 0) > {before}",
                           timeout=60_000)
    assert page.evaluate("() => document.activeElement.id") == "shot-heatmap"
    expect(tip).to_contain_text("window 0")
    page.keyboard.press("ArrowRight")
    expect(tip).to_contain_text("window 1")

    assert tenant.post(f"{url}/pause").json()["state"] == "paused"

    def timeline_matches():
        assembled = tenant.get(url).json()["progress"]["frames_assembled"]
        return page.locator(".timeline rect").count() == 24 * assembled and assembled
    assembled = wait_for(timeline_matches, 30, "the page's timeline to hold the assembled frames")
    assert loaded_with < 24 * assembled and assembled < 48
    assert page.evaluate("() => window.hivizLoadedOnce === true")  # swapped in, not reloaded
    expect(page.locator("#job-state")).to_have_text("paused")
    assert page.locator(".chart svg polyline").count() >= 4
    assert page.locator("#shot-heatmap rect.cell[data-ms]").count() == 24
    tenant.post(f"{url}/cancel")
    page.close()


def test_open_lists_follow_new_jobs_and_a_revoked_token(browser, api, make_tenant, farm_env, workers):
    """An open jobs list never showed a job submitted after it loaded, and after `hiviz token
    revoke` open pages went on polling into 401s showing stale data (found by the dashboard
    helper). The list now takes in new jobs, and a page whose token is gone goes to /login."""
    import redis

    from api.app.records import Records

    _, client = make_tenant("lists")
    page = browser.new_page(viewport={"width": 1280, "height": 900})
    page.context.add_cookies([{"name": "hiviz_token", "value": client.token, "url": api.url}])
    page.goto(api.url + "/")
    expect(page.locator("tr[data-job]")).to_have_count(0)
    job = client.post("/v1/jobs", json={**GRID_JOB, "frames": [0, 0]}).json()
    expect(page.locator(f"tr[data-job='{job['id']}']")).to_have_count(1, timeout=15_000)
    Records(redis.Redis.from_url(farm_env["HIVIZ_REDIS_URL"], decode_responses=True)).revoke_token(client.token)
    expect(page).to_have_url(api.url + "/login?next=%2F", timeout=15_000)
    page.close()


def test_a_cancelled_jobs_page_shows_the_windows_of_frames_never_assembled(browser, api, tenant, workers):
    """A failed or cancelled job's page showed only its assembled frames' windows, under a
    window count that said more were done (found by the dashboard helper): it now replays the
    job's events once for the others."""
    from tests.api.conftest import wait_for

    job = tenant.post("/v1/jobs", json={**GRID_JOB, "frames": [0, 47], "chunk": 48}).json()
    url = f"/v1/jobs/{job['id']}"
    wait_for(lambda: 0 < tenant.get(url).json()["progress"]["windows_done"], 60, "a window")
    tenant.post(f"{url}/cancel")
    progress = wait_job(tenant, job["id"])["progress"]
    # Cancelled after its first window: a frame needs all 24 windows' tasks (each over every
    # frame, chunk 48) to be assembled, so the rendered windows are in frames never assembled.
    partial = [f["frame"] for f in progress["frames"] if f["windows_done"] and not f["assembled"]]
    assert partial, progress["frames"][:3]
    page = browser.new_page(viewport={"width": 1280, "height": 900})
    page.context.add_cookies([{"name": "hiviz_token", "value": tenant.token, "url": api.url}])
    page.goto(f"{api.url}/jobs/{job['id']}")
    page.wait_for_function("() => document.body.dataset.sse === 'closed'", timeout=30_000)
    width = page.eval_on_selector(f"#strip .frame[data-frame='{partial[0]}'] .bar i", "i => i.style.width")
    assert width not in ("", "0%", "0.0%"), width
    page.close()


def test_the_api_docs_render_with_no_internet(browser, api):
    """/docs loaded Swagger UI from a CDN, so on a farm without internet it stayed blank. Here
    every request off this host is refused, and the page still lists the API's operations."""
    page = browser.new_page(viewport={"width": 1280, "height": 900})
    local = api.url.split("//", 1)[1].split("/", 1)[0]
    page.route("**/*", lambda route: route.continue_() if f"//{local}/" in route.request.url + "/"
               else route.abort())
    page.goto(api.url + "/docs")
    expect(page.locator(".opblock").first).to_be_visible(timeout=30_000)
    assert page.locator(".opblock").count() >= 20
    expect(page.locator(".opblock-summary-path", has_text="/v1/jobs").first).to_be_visible()
    page.close()


def test_a_workers_name_is_shown_as_text_in_the_window_details(browser, api, finished_job):
    """The details tip built its HTML from the window's worker name, which is whatever a
    worker's operator named it: `--name '<img src=x onerror=...>'` ran script on the job page
    and in report.html (found by the web security helper). The name is text now."""
    client, job = finished_job
    page = browser.new_page(viewport={"width": 1280, "height": 900})
    page.context.add_cookies([{"name": "hiviz_token", "value": client.token, "url": api.url}])
    page.goto(f"{api.url}/jobs/{job['id']}")
    cell = page.locator("#heatmap rect.cell[data-worker]").first
    expect(cell).to_be_attached(timeout=30_000)
    hostile = '<img src=x onerror="window.hivizXss=1">'
    cell.evaluate("(c, name) => { c.dataset.worker = name; }", hostile)
    cell.hover()
    tip = page.locator("#tip")
    expect(tip).to_contain_text(hostile)
    assert tip.locator("img").count() == 0
    page.wait_for_timeout(300)
    assert page.evaluate("() => window.hivizXss") is None
    page.close()
