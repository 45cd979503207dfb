"""The review page in a real browser (Debian's Chromium driven by Playwright): open it, pick a crack in the list,
reject it, reload and see it still rejected, make the report and find the crack gone from the PDF's crack table.

Screenshots of the page and of the 3-D view go to the test's folder, or to ``$TOWERSCAN_SCREENSHOTS`` when set
(``docs/`` has the demo's, made with ``tests/benchmarks/shoot_review.py``)."""

from __future__ import annotations

import os
import shutil
from collections.abc import Iterator
from pathlib import Path

import pytest
from playwright.sync_api import Page, expect, sync_playwright

from reports.review import load_review
from tests.browser import CHROMIUM_ARGS, chromium_path
from tests.test_report_pdf import pdf_text


@pytest.fixture
def page() -> Iterator[Page]:
    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=chromium_path(), args=CHROMIUM_ARGS)
        yield browser.new_page(viewport={"width": 1280, "height": 760})
        browser.close()


def shots_dir(tmp_path: Path) -> Path:
    folder = Path(os.environ.get("TOWERSCAN_SCREENSHOTS") or tmp_path / "shots")
    folder.mkdir(parents=True, exist_ok=True)
    return folder


def crack_table_rows(text: str) -> str:
    """The PDF's text before the rejected list, where every reported crack has its row."""
    return text.split("Rejected on review")[0]


def test_reject_in_the_browser_reload_and_report(served, page, tmp_path):
    work, server = served
    errors: list[str] = []
    page.on("pageerror", lambda err: errors.append(str(err)))
    page.goto(server.url)
    expect(page.locator("body")).to_have_attribute("data-ready", "true", timeout=60_000)
    rows = page.locator("#cracks tbody tr")
    expect(rows).to_have_count(5)
    assert "C002" in crack_table_rows(pdf_text(work / "report" / "report.pdf"))

    page.locator("#cracks tbody tr[data-id='C002']").click()
    expect(page.locator("#detail-title")).to_have_text("C002")
    expect(page.locator("#crops img").first).to_be_visible()
    page.fill("#note", "shadow of the ladder, not a crack")
    page.click("#reject")
    expect(page.locator("#cracks tbody tr[data-id='C002']")).to_have_class("reject selected")
    assert load_review(work / "review.yaml", {f"C00{k}" for k in range(1, 6)}).decision("C002") == "reject"

    page.reload()
    expect(page.locator("body")).to_have_attribute("data-ready", "true", timeout=60_000)
    expect(page.locator("#cracks tbody tr[data-id='C002']")).to_have_class("reject")
    page.locator("#cracks tbody tr[data-id='C002']").click()
    expect(page.locator("#note")).to_have_value("shadow of the ladder, not a crack")

    page.click("#make-report")
    expect(page.locator("#report-link")).to_be_visible(timeout=120_000)
    text = pdf_text(work / "report" / "report.pdf")
    assert "C002" not in crack_table_rows(text)
    assert "shadow of the ladder, not a crack" in text
    href = page.locator("#report-link").get_attribute("href")
    assert page.request.get(href.split("&")[0].replace("/report", server.url.split("/?")[0] + "/report", 1)).ok

    folder = shots_dir(tmp_path)
    page.screenshot(path=str(folder / "review-page.png"))
    page.locator("#viewer").screenshot(path=str(folder / "review-model.png"))
    assert (folder / "review-page.png").stat().st_size > 10_000
    assert not errors, errors


def test_the_page_without_the_token_is_refused(served, page):
    _, server = served
    response = page.goto(server.url.split("?")[0])
    assert response is not None and response.status == 403


def test_chromium_is_installed():
    # scripts/setup.sh installs Debian's chromium; without it the browser tests could not run at all.
    assert shutil.which(chromium_path()) or Path(chromium_path()).is_file()
