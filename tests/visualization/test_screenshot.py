"""The screenshot runner against stand-in browsers: shell scripts that take the same
arguments as Chromium and write a picture, hang after writing it, hang without writing, or
fail on the first attempt only. Real Chromium renders are checked in test_recording.py."""

import time

import numpy as np
import pytest
from PIL import Image

from lqgobs_drake.visualization.screenshot import ScreenshotError, take_screenshot

_WRITE = """
for a in "$@"; do case "$a" in --screenshot=*) out="${a#--screenshot=}";; esac; done
cp "$(dirname "$0")/picture.png" "$out"
"""


def _browser(tmp_path, body: str):
    """An executable stand-in at ``tmp_path/browser`` and the picture it copies."""
    Image.fromarray(np.full((6, 8, 3), [10, 200, 30], dtype=np.uint8)).save(
        tmp_path / "picture.png"
    )
    script = tmp_path / "browser"
    script.write_text("#!/bin/sh\n" + body)
    script.chmod(0o755)
    html = tmp_path / "run.html"
    html.write_text("<html></html>")
    return str(script), html


def _shoot(tmp_path, browser, html, **options):
    """``take_screenshot`` of ``html`` to ``tmp_path/out.png`` with the stand-in ``browser``."""
    return take_screenshot(
        html, tmp_path / "out.png", animation_seconds=1.0, chromium=browser, **options
    )


def test_a_browser_that_exits_gives_its_picture(tmp_path):
    browser, html = _browser(tmp_path, _WRITE)
    png = _shoot(tmp_path, browser, html)
    assert (
        np.asarray(Image.open(png)).tolist()
        == np.asarray(Image.open(tmp_path / "picture.png")).tolist()
    )


def test_a_browser_that_hangs_after_writing_is_stopped_at_once(tmp_path):
    # The picture is taken as soon as it is complete, long before the 20 s timeout.
    browser, html = _browser(tmp_path, _WRITE + "sleep 600\n")
    start = time.monotonic()
    _shoot(tmp_path, browser, html, timeout_s=20.0)
    assert time.monotonic() - start < 10.0  # ample: a poll is 0.25 s, the script a few ms


def test_a_browser_that_hangs_once_is_retried(tmp_path):
    # The first attempt hangs without writing; the second writes. A marker file counts them.
    body = 'n="$(dirname "$0")/count"; echo x >> "$n"\n'
    body += 'if [ "$(wc -l < "$n")" -lt 2 ]; then sleep 600; fi\n' + _WRITE
    browser, html = _browser(tmp_path, body)
    _shoot(tmp_path, browser, html, timeout_s=1.0, attempts=3)
    assert (tmp_path / "count").read_text().count("x") == 2


def test_a_browser_that_never_writes_fails_after_every_attempt(tmp_path):
    body = 'echo x >> "$(dirname "$0")/count"\nsleep 600\n'
    browser, html = _browser(tmp_path, body)
    with pytest.raises(ScreenshotError, match="3 attempts"):
        _shoot(tmp_path, browser, html, timeout_s=0.5, attempts=3)
    assert (tmp_path / "count").read_text().count("x") == 3
    assert not (tmp_path / "out.png").exists()


def test_a_truncated_picture_is_not_taken(tmp_path):
    # Half a PNG on disk (a write in progress, then the browser dies) is not a picture.
    body = _WRITE + 'head -c 40 "$out" > "$out.part"; mv "$out.part" "$out"\n'
    browser, html = _browser(tmp_path, body)
    with pytest.raises(ScreenshotError):
        _shoot(tmp_path, browser, html, timeout_s=2.0, attempts=1)


def test_bad_arguments_are_refused_before_any_render(tmp_path):
    browser, html = _browser(tmp_path, 'echo x >> "$(dirname "$0")/count"\n' + _WRITE)
    with pytest.raises(ValueError, match="missing.html"):
        take_screenshot(
            tmp_path / "missing.html", tmp_path / "o.png", animation_seconds=1.0, chromium=browser
        )
    with pytest.raises(ValueError, match="nowhere"):
        take_screenshot(
            html, tmp_path / "nowhere" / "o.png", animation_seconds=1.0, chromium=browser
        )
    with pytest.raises(ValueError, match="attempts=0"):
        take_screenshot(
            html, tmp_path / "o.png", animation_seconds=1.0, chromium=browser, attempts=0
        )
    assert not (tmp_path / "count").exists()
