"""The dashboard's pages over plain HTTP (the browser tests drive them in Chromium): what they
say and what they let a browser keep."""

from __future__ import annotations

from tests.api import bundles
from tests.api.conftest import SMALL_JOB, wait_job

HTML = {"Accept": "text/html"}


def _page_headers(tenant) -> dict[str, str]:
    """A browser's: the dashboard reads the login cookie, not the bearer header."""
    return {**HTML, "Cookie": f"hiviz_token={tenant.token}"}


def test_a_bad_dashboard_url_is_a_page_and_tenant_pages_are_not_cached(tenant, workers):
    """/jobs/ID?frame=-1 and /?state=bogus answered raw problem+json; pages had no
    Cache-Control, so Back after logout showed the tenant's jobs again (found by the dashboard
    helper). The JSON API still answers JSON."""
    job = tenant.post("/v1/jobs", json=SMALL_JOB).json()
    wait_job(tenant, job["id"])
    for url in (f"/jobs/{job['id']}?frame=-1", "/?state=bogus"):
        page = tenant.get(url, headers=_page_headers(tenant))
        assert page.status_code == 422 and page.headers["content-type"].startswith("text/html"), url
        assert ("frame" if "frame" in url else "state") in page.text and "<html" in page.text
    api = tenant.get("/v1/jobs?state=bogus", headers=HTML)
    assert api.status_code == 422 and api.headers["content-type"].startswith("application/problem+json")
    for url in ("/", f"/jobs/{job['id']}", "/scenes", "/workers"):
        page = tenant.get(url, headers=_page_headers(tenant))
        assert page.status_code == 200 and page.headers.get("cache-control") == "no-store", url


def test_the_jobs_list_names_an_uploaded_scene_by_its_file(tenant, workers):
    scene = tenant.post("/v1/scenes", content=bundles.cube_glb(size=1.9), params={"filename": "lobby.glb", "wait": 60},
                        headers={"Content-Type": "application/octet-stream"}).json()
    job = tenant.post("/v1/jobs", json={**SMALL_JOB, "scene": scene["id"]}).json()
    listed = next(j for j in tenant.get("/v1/jobs").json()["jobs"] if j["id"] == job["id"])
    assert listed["scene"] == scene["id"] and listed["scene_file"] == "lobby.glb"
    assert "lobby.glb" in tenant.get("/", headers=_page_headers(tenant)).text
    wait_job(tenant, job["id"])


def test_login_and_logout_from_another_site_are_refused(api, tenant):
    """Any web page could post a token of its own to /login, so the victim's browser then worked
    in the attacker's tenant (login CSRF), or post to /logout (found by the web security
    helper). Writes a browser marks as cross-site are refused; the login page's own post works."""
    import httpx

    form = {"token": tenant.token, "next": "/scenes"}
    with httpx.Client(base_url=api.url, timeout=30) as browser:
        for headers in ({"Origin": "http://localhost:8490"}, {"Sec-Fetch-Site": "cross-site"}):
            for path, data in (("/login", form), ("/logout", None)):
                refused = browser.post(path, data=data, headers=headers)
                assert refused.status_code == 403 and "hiviz_token" not in refused.headers.get("set-cookie", ""), path
        same = browser.post("/login", data=form, headers={"Origin": api.url, "Sec-Fetch-Site": "same-origin"})
        assert same.status_code in (200, 303) and "hiviz_token=" in same.headers.get("set-cookie", ""), same.text


def test_pages_may_not_be_framed_and_odd_requests_are_4xx(api, tenant):
    """Found by the web security helper: no page forbade framing (clickjacking of the controls);
    a trailing slash redirected to whatever Host the request named; a 5,000-character multipart
    boundary was a 500."""
    import httpx

    page = tenant.get("/login")
    assert page.headers["x-frame-options"] == "DENY" and "frame-ancestors 'none'" in page.headers["content-security-policy"]
    slash = httpx.get(api.url + "/v1/jobs/", headers={"Host": "evil.example",
                                                      "Authorization": f"Bearer {tenant.token}"})
    assert slash.status_code == 404 and "evil.example" not in slash.headers.get("location", "")
    boundary = "b" * 5000
    upload = tenant.post("/v1/scenes", content=f"--{boundary}\r\n".encode(),
                         headers={"Content-Type": f"multipart/form-data; boundary={boundary}"})
    assert upload.status_code == 422 and "70 characters" in upload.json()["detail"], upload.text
