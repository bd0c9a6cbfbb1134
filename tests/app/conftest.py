"""Fixtures shared by the dashboard's browser tests."""

import pytest

from granviz.cli.browser import chromium_available, launch_browser


def pytest_collection_modifyitems(config, items):
    """Every test of a ``test_browser*.py`` module drives Chromium: mark it
    ``browser``, and skip it only where Debian's Chromium is missing (.ci/run
    installs it, so CI never skips)."""
    missing = None
    for item in items:
        if item.path.name.startswith("test_browser"):
            item.add_marker(pytest.mark.browser)
            if missing is None:
                missing = not chromium_available()
            if missing:
                item.add_marker(pytest.mark.skip(
                    reason="Debian's Chromium (/usr/bin/chromium) is not installed; "
                           ".ci/run installs it"))


@pytest.fixture(scope="module")
def browser():
    """Debian's Chromium through Playwright, one per test module."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        b = launch_browser(pw)
        yield b
        b.close()
