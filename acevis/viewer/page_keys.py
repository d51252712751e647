"""Keys pressed on the control panel's widgets stay there: arrow keys on the step slider move the
step, never the 3D camera.

viser's page moves its camera on arrow keys and W/A/S/D/Q/E from a ``keydown`` listener on
``document``, skipping only text inputs (``INPUT``, ``TEXTAREA``, ``SELECT``); a Mantine slider's
thumb is a ``div`` with ``role="slider"``, so an arrow key that moves the slider also orbits the
camera. :data:`KEY_GUARD_JS`, put first into the page's ``<head>`` by :func:`inject`, adds a
``document`` listener that runs before viser's (registered first, while the page is parsed; viser's
bundle is a deferred module) and stops the event there when it comes from a panel widget: the
widget (React listens on the root element, below ``document``) has already handled it.

:func:`inject` rewrites the HTML responses of viser's file server (the access gate calls it on
every response it lets through, :mod:`acevis.viewer.access`); other responses pass untouched.
"""

from __future__ import annotations

import dataclasses
import gzip
from typing import Any

WIDGET_SELECTOR = ('[role="slider"],[role="tab"],[role="checkbox"],[role="switch"],[role="option"],'
                   '[role="combobox"],[role="listbox"],[role="radio"],button')
"""Elements whose key presses belong to them (their ARIA roles, as Mantine renders them)."""

KEY_GUARD_JS = (
    "<script>/* acevis: panel widgets keep their keys (acevis.viewer.page_keys) */"
    "document.addEventListener('keydown',function(e){var t=e.target;"
    f"if(t&&t.closest&&t.closest('{WIDGET_SELECTOR}')){{e.stopImmediatePropagation();window.acevisKeysKept="
    "(window.acevisKeysKept||0)+1;}});</script>"
)
"""The listener :func:`inject` adds; it counts what it kept in ``window.acevisKeysKept`` (tests)."""


def inject(response: Any, scripts: tuple[str, ...] | None = None) -> Any:
    """``response`` (a ``websockets`` HTTP response) with ``scripts`` (default :data:`KEY_GUARD_JS`
    and the chart clicks' :data:`~acevis.viewer.plot_clicks.PLOT_CLICK_JS`) first in its ``<head>``
    when it is a 200 HTML page (gzip or not), else unchanged."""
    if scripts is None:
        from acevis.viewer.plot_clicks import PLOT_CLICK_JS

        scripts = (KEY_GUARD_JS, PLOT_CLICK_JS)
    if response is None or getattr(response, "status_code", 0) != 200:
        return response
    headers = response.headers
    if not str(headers.get("Content-Type", "")).startswith("text/html"):
        return response
    zipped = headers.get("Content-Encoding", "") == "gzip"
    body = gzip.decompress(response.body) if zipped else bytes(response.body)
    if b"acevis.viewer.page_keys" in body or b"<head>" not in body:
        return response
    body = body.replace(b"<head>", b"<head>" + "".join(scripts).encode(), 1)
    payload = gzip.compress(body) if zipped else body
    del headers["Content-Length"]
    headers["Content-Length"] = str(len(payload))
    return dataclasses.replace(response, body=payload)
