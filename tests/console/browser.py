"""Headless Chromium for the console tests: Debian's ``chromium`` and ``chromium-driver``
driven by Selenium (no Selenium Manager download), and screenshot pixel helpers."""

from __future__ import annotations

import io
import os
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import pytest

CHROMIUM = Path("/usr/bin/chromium")
CHROMEDRIVER = Path("/usr/bin/chromedriver")
FLAGS = ["--headless=new", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--disable-dev-shm-usage", "--force-device-scale-factor=1", "--window-size=1400,900"]


def require_browser() -> None:
    """Skip (or fail with ``GCS_REQUIRE_BROWSER=1``) when the browser stack is missing."""
    missing = [str(p) for p in (CHROMIUM, CHROMEDRIVER) if not p.exists()]
    try:
        import selenium  # noqa: F401
    except ImportError:
        missing.append("the Python package selenium (pip install -e '.[dev]')")
    if missing:
        reason = (f"browser test needs {', '.join(missing)}; install with "
                  "'apt-get install -y chromium chromium-driver'")
        if os.environ.get("GCS_REQUIRE_BROWSER") == "1":
            pytest.fail(f"GCS_REQUIRE_BROWSER=1: {reason}")
        pytest.skip(reason)


@contextmanager
def chromium() -> Iterator[Any]:
    """A headless Chromium WebDriver with a fresh profile, quit and cleaned afterwards."""
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    profile = tempfile.mkdtemp(prefix="gcs-chromium-")
    options = webdriver.ChromeOptions()
    options.binary_location = str(CHROMIUM)
    for flag in [*FLAGS, f"--user-data-dir={profile}"]:
        options.add_argument(flag)
    driver = webdriver.Chrome(service=Service(executable_path=str(CHROMEDRIVER)), options=options)
    try:
        driver.set_page_load_timeout(30)
        yield driver
    finally:
        driver.quit()
        shutil.rmtree(profile, ignore_errors=True)


def screenshot_rgb(driver: Any) -> np.ndarray:
    """The viewport as ``(height, width, 3)`` uint8 RGB."""
    import matplotlib.image

    image = matplotlib.image.imread(io.BytesIO(driver.get_screenshot_as_png()), format="png")
    rgb = image[..., :3]
    return np.rint(rgb * 255).astype(np.uint8) if rgb.dtype != np.uint8 else rgb


def color_mask(rgb: np.ndarray, color: tuple[int, int, int], *, tolerance: int = 10) -> np.ndarray:
    """``(h, w)`` bool: pixels within ``tolerance`` of ``color`` on every channel."""
    diff = np.abs(rgb.astype(np.int16) - np.asarray(color, dtype=np.int16))
    return np.all(diff <= tolerance, axis=-1)


def centroid(mask: np.ndarray) -> tuple[float, float] | None:
    """Mean ``(x, y)`` pixel of ``mask``; None when empty."""
    ys, xs = np.nonzero(mask)
    if xs.size == 0:
        return None
    return float(xs.mean()), float(ys.mean())
