"""Debian's Chromium for the browser tests and the screenshot script: where it is and how it is started.

Playwright's own browser download cannot be reached here, so its Python package drives the Chromium
that ``scripts/setup.sh`` installs from Debian. WebGL runs on SwiftShader (software), as no GPU is there.
"""

from __future__ import annotations

import os
import shutil

CHROMIUM_ARGS = ["--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--no-sandbox"]
"""Software WebGL for three.js; no sandbox, since CI runs as root (Chromium refuses its sandbox as root)."""


def chromium_path() -> str:
    """``$CHROMIUM`` if set, else Debian's ``chromium`` on the PATH (``/usr/bin/chromium``)."""
    return os.environ.get("CHROMIUM") or shutil.which("chromium") or "/usr/bin/chromium"
