"""Pictures of a saved recording, rendered by headless Chromium.

``take_screenshot`` runs ``screenshot_command`` (``visualization.meshcat``) and returns the
PNG it wrote. Headless Chromium with a virtual-time budget is not reliable on a loaded
machine: measured here (Chromium 156, two cores, two renders at a time), about one render in
eight never exits, and of those about half never write the picture. So the runner polls for
the picture instead of waiting for the process: as soon as a complete PNG is on disk the
browser is stopped, and a render that has written nothing after ``timeout_s`` is stopped and
started again, with a fresh profile, up to ``attempts`` times.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import tempfile
import time
from pathlib import Path

from PIL import Image

from .meshcat import screenshot_command

POLL_S = 0.25


class ScreenshotError(RuntimeError):
    """Chromium did not produce a picture in any attempt."""


def take_screenshot(
    html,
    png,
    *,
    animation_seconds: float,
    budget_ms: int | None = None,
    timeout_s: float = 30.0,
    attempts: int = 4,
    chromium: str | None = None,
    size: tuple[int, int] = (800, 600),
) -> Path:
    """Render the recording ``html`` to ``png`` (``size`` px) and return ``png``'s path.

    ``animation_seconds`` (s): the recording's length; the picture shows its end, or the
    instant ``budget_ms`` (ms of virtual time, loading included) when given. Each attempt
    runs in a fresh Chromium profile for at most ``timeout_s`` (s; a good render takes
    3-15 s on two cores); the first complete PNG wins. Raises ``ValueError`` for a missing
    ``html``, a ``png`` whose folder does not exist or bad counts, ``FileNotFoundError``
    when Chromium is not installed and ``ScreenshotError`` when no attempt wrote a picture.
    """
    html, png = Path(html), Path(png)
    if not html.is_file():
        raise ValueError(f"take_screenshot: html {str(html)!r} is not a file")
    if not png.parent.is_dir():
        raise ValueError(f"take_screenshot: the folder of png {str(png)!r} does not exist")
    if attempts < 1 or not timeout_s > 0:
        raise ValueError(
            f"take_screenshot: attempts={attempts} must be >= 1 and timeout_s={timeout_s} > 0"
        )
    chromium = chromium or shutil.which("chromium")
    if chromium is None:
        raise FileNotFoundError("take_screenshot: chromium is not installed")
    for _ in range(attempts):
        png.unlink(missing_ok=True)
        with tempfile.TemporaryDirectory(prefix="chromium-profile-") as profile:
            cmd = screenshot_command(
                html,
                png,
                animation_seconds=animation_seconds,
                profile=profile,
                chromium=chromium,
                size=size,
                budget_ms=budget_ms,
            )
            if _render(cmd, png, timeout_s=timeout_s):
                return png
    raise ScreenshotError(
        f"take_screenshot: chromium wrote no picture of {str(html)!r} in {attempts} attempts "
        f"of {timeout_s:g} s"
    )


def _render(cmd: list[str], png: Path, *, timeout_s: float) -> bool:
    """Run one render; True once ``png`` holds a complete picture. The browser (its whole
    process group) is stopped when the picture is complete or the time is up."""
    process = subprocess.Popen(
        cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True
    )
    deadline = time.monotonic() + timeout_s
    try:
        while time.monotonic() < deadline:
            finished = process.poll() is not None
            if _complete_png(png):
                return True
            if finished:
                return False
            time.sleep(POLL_S)
        return False
    finally:
        _stop(process)


def _complete_png(png: Path) -> bool:
    """True when ``png`` exists and decodes whole (not a picture still being written)."""
    try:
        with Image.open(png) as img:
            img.load()
        return True
    except (OSError, SyntaxError):
        return False


def _stop(process: subprocess.Popen) -> None:
    if process.poll() is None:
        try:
            os.killpg(process.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    process.wait()
