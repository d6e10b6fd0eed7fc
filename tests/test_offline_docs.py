"""/docs and /redoc with the network blocked, in real headless Chromium: every request that
does not go to the console is refused, and both pages still draw the API (issue 31)."""

from __future__ import annotations

from pathlib import Path
from urllib.parse import urlparse

import pytest

from tests.console_env import ServerProcess
from tests.test_server_process import ARGS, CHROMIUM, SCREENSHOTS

pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="Debian chromium is not installed (make test installs it)")


def test_the_api_docs_need_no_internet(tmp_path: Path) -> None:
    from playwright.sync_api import Route, sync_playwright

    SCREENSHOTS.mkdir(parents=True, exist_ok=True)
    server = ServerProcess(tmp_path / "data").start()
    console_host = urlparse(server.url).netloc
    blocked: list[str] = []

    def only_the_console(route: Route) -> None:
        if urlparse(route.request.url).netloc == console_host:
            route.continue_()
        else:
            blocked.append(route.request.url)
            route.abort("internetdisconnected")

    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
            context = browser.new_context(viewport={"width": 1300, "height": 900})
            context.route("**/*", only_the_console)
            page = context.new_page()
            page.goto(f"{server.url}/docs")
            page.wait_for_selector(".swagger-ui .info .title", timeout=20000)
            assert "Virtual fashion show console" in (page.text_content(".swagger-ui .info .title") or "")
            page.wait_for_selector(".opblock-tag", timeout=20000)
            assert page.locator(".opblock").count() > 20  # the routes are drawn, not only the title
            page.screenshot(path=str(SCREENSHOTS / "docs_offline.png"))
            page.goto(f"{server.url}/redoc")
            page.wait_for_selector("h1", timeout=20000)
            assert "Virtual fashion show console" in (page.text_content("h1") or "")
            page.wait_for_function("document.body.innerText.includes('/api/shows')", timeout=20000)
            browser.close()
        assert blocked == [], f"the docs asked the internet for {blocked}"
    finally:
        server.stop()
