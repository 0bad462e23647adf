"""The operator page's front door: Drake's Meshcat page, served with its controls panel open.

Drake 1.51's Meshcat page starts with the controls panel collapsed ("Open
Controls"), and nothing in its API (SetProperty, MeshcatParams, URL
parameters) opens it: the panel is a dat.GUI that the page closes when it
builds its scene tree, outside the scene that SetProperty reaches. So the arm
serves, on a port of its own (localhost), the page that Drake's Meshcat
server serves (read from it at start, never copied into this repository),
with two changes: its websocket is Drake's, and a last line opens the panel
(with its Scene tree folded) and widens it for the status rows. Every other
request (the script, meshes and textures) is relayed to the Drake server, so
the page's requests stay on its own origin. Everything
else (scene, sliders, buttons, reconnection) is Drake's. When the page does
not have the expected text (another Drake release), `url` is Drake's own page
and `patched` is False: the panel is then collapsed, nothing else is lost.
"""

from __future__ import annotations

import http.server
import json
import logging
import threading
import urllib.error
import urllib.request

log = logging.getLogger("synteleop.arm")

# Width of the controls panel [px]: room for the status rows (dat.GUI's default is 245).
PANEL_WIDTH_PX = 400
# Meshcat runs a button's key on any keydown that reaches `window`, also while the operator types a
# number into a slider's box (typing 0.35 into z would send k = 0, then k = 3). Keys typed into a text
# field stop at `document`, after the field's own handlers (Enter still commits the value).
TYPING_GUARD_JS = (
    "document.addEventListener('keydown', (e) => { const t = e.target;"
    " if (t && (t.tagName === 'INPUT' || t.tagName === 'TEXTAREA' || t.isContentEditable)) e.stopPropagation(); });"
)
_WS_LINE = "url = location.toString();"
_END = "</body>"


def drake_page_html(web_url: str, timeout_s: float = 10.0) -> str:
    """The page the Meshcat server at web_url serves."""
    with urllib.request.urlopen(web_url.rstrip("/") + "/", timeout=timeout_s) as reply:
        return reply.read().decode()


def patch_page(html: str, ws_url: str) -> str | None:
    """Drake's page connected to the Meshcat websocket ws_url, with its panel open; None when an anchor of
    the patch is not in `html` exactly once."""
    if html.count(_WS_LINE) != 1 or html.count(_END) != 1:
        return None
    html = html.replace(_WS_LINE, f"url = {json.dumps(ws_url)};")
    opener = (
        "<script>viewer.gui.open(); viewer.gui.__folders['Scene'].close();"
        f" viewer.gui.width = {PANEL_WIDTH_PX}; document.body.style.overflow = 'hidden';"
        f" {TYPING_GUARD_JS}</script>\n"
    )
    return html.replace(_END, opener + _END)


class PageServer:
    """Serves the patched page at http://localhost:PORT/ from a daemon thread."""

    def __init__(self, meshcat, port: int = 0, host: str = "localhost"):
        try:
            page = patch_page(drake_page_html(meshcat.web_url()), meshcat.ws_url())
        except OSError as exc:
            log.warning("arm: cannot read Drake's Meshcat page (%s)", exc)
            page = None
        self.patched = page is not None
        self._server = None
        if not self.patched:
            log.warning("arm: Drake's Meshcat page has changed; serving it unpatched (controls collapsed)")
            self.url = meshcat.web_url()
            return
        body = page.encode()
        self._server = http.server.ThreadingHTTPServer((host, port), _handler(body, meshcat.web_url()))
        self._server.daemon_threads = True
        self.url = f"http://{host}:{self._server.server_address[1]}/"
        threading.Thread(target=self._server.serve_forever, name="page-server", daemon=True).start()

    def close(self) -> None:
        if self._server is not None:
            self._server.shutdown()
            self._server.server_close()


def _handler(body: bytes, drake_url: str):
    class Handler(http.server.BaseHTTPRequestHandler):
        def do_GET(self):  # noqa: N802 - http.server's name
            if self.path.split("?", 1)[0] in ("/", "/index.html", "/meshcat.html"):
                self._reply(200, "text/html; charset=utf-8", body)
            else:
                self._relay()

        def _relay(self):
            """Everything else (the script, meshes, textures: content-addressed URLs) from Drake's server, so
            that the page's requests stay on its own origin."""
            try:
                with urllib.request.urlopen(drake_url.rstrip("/") + self.path, timeout=30) as reply:
                    data = reply.read()
                    kind = reply.headers.get("Content-Type", "application/octet-stream")
            except urllib.error.HTTPError as exc:
                self.send_error(exc.code)
                return
            except OSError:
                self.send_error(502)
                return
            self._reply(200, kind, data)

        def _reply(self, status: int, kind: str, data: bytes):
            self.send_response(status)
            self.send_header("Content-Type", kind)
            self.send_header("Content-Length", str(len(data)))
            self.send_header("Cache-Control", "no-store")
            self.end_headers()
            self.wfile.write(data)

        def log_message(self, format, *args):  # noqa: A002 - http.server's signature
            log.debug("page server: " + format, *args)

    return Handler
