"""Shared helpers for the headless-Chromium tests: launch Debian chromium offline, find viser widgets, read images.

    with chromium() as ctx:
        page = open_viser(ctx, wb.viser_url)
        src = image_src(page, "Overhead camera")
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from pathlib import Path
from urllib.parse import urlparse

CHROMIUM = os.environ.get("ICIVLA_CHROMIUM", "/usr/bin/chromium")
ALLOWED_HOSTS = {"127.0.0.1"}
CHROMIUM_FLAGS = [
    "--headless=new", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync", "--disable-dev-shm-usage",
    "--use-gl=angle", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
]


def chromium_available() -> bool:
    if not Path(CHROMIUM).exists():
        return False
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return False
    return True


def _offline_route(route) -> None:
    """Let through only requests to loopback (and inline data/blob URLs); abort everything else."""
    url = route.request.url
    if url.startswith(("data:", "blob:")) or urlparse(url).hostname in ALLOWED_HOSTS:
        route.continue_()
    else:
        route.abort()


@contextlib.contextmanager
def chromium(viewport=(1400, 900)):
    """A persistent Chromium context with a fresh profile dir that can reach only 127.0.0.1."""
    from playwright.sync_api import sync_playwright

    profile = tempfile.mkdtemp(prefix="icivla-chromium-")
    try:
        with sync_playwright() as pw:
            ctx = pw.chromium.launch_persistent_context(
                profile, executable_path=CHROMIUM, headless=True, args=CHROMIUM_FLAGS,
                viewport={"width": viewport[0], "height": viewport[1]},
            )
            try:
                ctx.route("**/*", _offline_route)
                yield ctx
            finally:
                ctx.close()
    finally:
        shutil.rmtree(profile, ignore_errors=True)


def open_viser(ctx, url: str, timeout_ms: float = 30_000):
    """Open the viser client and wait until its GUI panel has rendered."""
    page = ctx.pages[0] if ctx.pages else ctx.new_page()
    page.goto(url, wait_until="domcontentloaded", timeout=timeout_ms)
    page.get_by_role("button", name="Run expert").wait_for(state="visible", timeout=timeout_ms)
    return page


def click_button(page, name: str) -> None:
    page.get_by_role("button", name=name, exact=True).click()


def image_locator(page, label: str):
    """The ``<img>`` of the viser image widget labelled ``label`` (the label is a ``<p>`` just before it)."""
    return page.locator(f"xpath=//p[normalize-space(.)='{label}']/following-sibling::div[1]//img").first


def image_src(page, label: str) -> str | None:
    """The current ``src`` (a blob: URL, new at every update) of the viser image labelled ``label``."""
    return image_locator(page, label).get_attribute("src")


def image_bytes(page, label: str, tries: int = 5) -> bytes:
    """The encoded bytes of the image labelled ``label`` as the browser holds them now."""
    loc = image_locator(page, label)
    for _ in range(tries):  # an update may revoke the blob URL between reading and fetching it
        data = loc.evaluate(
            """async (img) => {
                try {
                    const buf = await (await fetch(img.src)).arrayBuffer();
                    return Array.from(new Uint8Array(buf));
                } catch (e) { return null; }
            }"""
        )
        if data:
            return bytes(data)
    raise RuntimeError(f"could not read the image labelled {label!r}")


def text_box_near_label(page, label: str):
    """viser's ``<label for>`` does not point at its input; find the input after the label text instead."""
    return page.locator(f"xpath=//*[normalize-space(text())='{label}']/following::input[1]")


def maybe_screenshot(page, name: str) -> Path | None:
    """Save ``<$ICIVLA_SCREENSHOT_DIR>/<name>.png`` when that variable is set (to look at what a test saw)."""
    out = os.environ.get("ICIVLA_SCREENSHOT_DIR")
    if not out:
        return None
    path = Path(out) / f"{name}.png"
    path.parent.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(path))
    return path


def body_text(page) -> str:
    return page.evaluate("() => document.body.innerText")
