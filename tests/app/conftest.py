"""Fixtures shared by the dashboard's browser tests."""

import pytest

from granviz.cli.browser import launch_browser


@pytest.fixture(scope="module")
def browser():
    """Debian's Chromium through Playwright, one per test module."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        b = launch_browser(pw)
        yield b
        b.close()
