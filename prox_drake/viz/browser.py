"""Screenshots of a review page with headless Chromium (Debian's ``chromium``), if installed.

Flags as measured in the project notes: plain ``--headless --disable-gpu`` renders WebGL; the
SwiftShader pair is the fallback.  Virtual time (``--virtual-time-budget``) lets the page load
its embedded messages before the shot; it does not run the animation clock, so the shot shows the
frame the page starts on (the review page's ``?frame=k``, default 0).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import tempfile
from pathlib import Path

FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
         "--disable-component-update", "--disable-sync", "--no-first-run"]


def find_chromium() -> str | None:
    """Path of a Chromium binary, or None."""
    for name in ("chromium", "chromium-browser", "google-chrome"):
        path = shutil.which(name)
        if path:
            return path
    return "/usr/bin/chromium" if os.path.exists("/usr/bin/chromium") else None


def screenshot(page: str | os.PathLike, png: str | os.PathLike, size: tuple[int, int] = (1280, 800),
               budget_ms: int = 10000, swiftshader: bool = False, timeout: float = 120.0) -> Path | None:
    """Screenshot ``page`` (a URL, or an HTML file path) into ``png``; None if there is no Chromium
    or it wrote nothing."""
    exe = find_chromium()
    if exe is None:
        return None
    url = str(page) if "://" in str(page) else Path(page).resolve().as_uri()
    png = Path(png).resolve()
    png.parent.mkdir(parents=True, exist_ok=True)
    extra = ["--use-angle=swiftshader", "--enable-unsafe-swiftshader"] if swiftshader else []
    with tempfile.TemporaryDirectory(prefix="prox_chromium_") as profile:
        cmd = [exe, *FLAGS, *extra, f"--user-data-dir={profile}", f"--window-size={size[0]},{size[1]}",
               f"--virtual-time-budget={budget_ms}", f"--screenshot={png}", url]
        try:
            subprocess.run(cmd, capture_output=True, timeout=timeout)
        except (OSError, subprocess.TimeoutExpired):
            return None
    return png if png.is_file() else None
