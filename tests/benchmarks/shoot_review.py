"""Screenshots of the review page and of its 3-D view for a finished workspace (``docs/`` has the demo's).

    python tests/benchmarks/shoot_review.py -w demo/ -o docs/

Serves ``towerscan review`` on a free port for the time it takes, opens the page in Debian's Chromium
(Playwright), selects the crack the list puts first (the most severe), and writes ``review-page.png`` and
``review-model.png`` (the textured model as the page's default camera shows it, the crack tubes hidden),
reduced to small PNGs.
Nothing in the workspace is changed. Prints the time each step took and writes them as JSON (``--json``).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from PIL import Image
from playwright.sync_api import expect, sync_playwright

from tests.browser import CHROMIUM_ARGS, chromium_path
from webreview.server import review_server

SHOT_WIDTH_PX = 960
"""Width of the PNGs in docs/ (kept small: they are committed)."""


def _small_png(path: Path, width_px: int) -> None:
    with Image.open(path) as image:
        image = image.convert("RGB")
        height = round(image.height * width_px / image.width)
        image.resize((width_px, height), Image.Resampling.LANCZOS).quantize(colors=192).save(path, optimize=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("-w", "--workspace", required=True, type=Path)
    parser.add_argument("-o", "--output", required=True, type=Path, help="folder for the two PNGs")
    parser.add_argument("--json", type=Path, help="write the timings here")
    args = parser.parse_args()
    args.output.mkdir(parents=True, exist_ok=True)
    timings: dict[str, float] = {}
    start = time.perf_counter()
    server = review_server(args.workspace, port=0)
    server.serve_in_thread()
    try:
        with sync_playwright() as playwright:
            browser = playwright.chromium.launch(executable_path=chromium_path(), args=CHROMIUM_ARGS)
            page = browser.new_page(viewport={"width": 1440, "height": 860})
            page.goto(server.url)
            expect(page.locator("body")).to_have_attribute("data-ready", "true", timeout=300_000)
            timings["page and model loaded_s"] = round(time.perf_counter() - start, 2)
            page.uncheck("#show-cracks")  # the concrete under the cracks: the texture shows them
            page.wait_for_timeout(500)
            page.locator("#viewer").screenshot(path=str(args.output / "review-model.png"))
            page.check("#show-cracks")
            first = page.locator("#cracks tbody tr").first
            if first.count():
                first.click()
                expect(page.locator("#detail")).to_be_visible()
                page.wait_for_timeout(1500)  # the crops load
            page.screenshot(path=str(args.output / "review-page.png"))
            timings["screenshots_s"] = round(time.perf_counter() - start, 2)
            browser.close()
    finally:
        server.shutdown()
        server.server_close()
    for name in ("review-page.png", "review-model.png"):
        _small_png(args.output / name, SHOT_WIDTH_PX)
        print(f"{args.output / name}: {(args.output / name).stat().st_size // 1024} KiB")
    for key, value in timings.items():
        print(f"{key:>28}  {value:8.2f}")
    if args.json:
        args.json.write_text(json.dumps({"workspace": str(args.workspace), "timings": timings}, indent=2))


if __name__ == "__main__":
    main()
