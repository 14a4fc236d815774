"""Serve one review page over HTTP (standard library only): ``view.py``'s live view.

The live page is the same page as ``view.py --html`` writes (Drake's StaticHtml with the review
panel, see ``meshcat_view``), so both have the same panel and one port to forward from a remote
box.  It binds 127.0.0.1 unless told otherwise; ``0.0.0.0`` exposes it to the network (no
authentication: the caller warns).
"""

from __future__ import annotations

import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

from prox_drake.errors import InputError

DEFAULT_PORTS = range(7000, 7100)


class ReviewServer:
    """A background HTTP server answering ``/`` (and ``/index.html``) with ``html``.

    Args:
        html: the page.
        host: interface to bind ("127.0.0.1" by default; "0.0.0.0" for every interface).
        port: TCP port; None takes the first free one of 7000-7099.

    Raises:
        InputError if the port is taken or the host cannot be bound.
    """

    def __init__(self, html: str, host: str = "127.0.0.1", port: int | None = None):
        body = html.encode()

        class Handler(BaseHTTPRequestHandler):
            def do_GET(self):  # noqa: N802 (http.server's name)
                if self.path.split("?")[0].split("#")[0] not in ("/", "/index.html"):
                    self.send_error(404)
                    return
                self.send_response(200)
                self.send_header("Content-Type", "text/html; charset=utf-8")
                self.send_header("Content-Length", str(len(body)))
                self.end_headers()
                self.wfile.write(body)

            def log_message(self, *args):  # quiet
                pass

        ports = [port] if port is not None else list(DEFAULT_PORTS)
        last = None
        for p in ports:
            try:
                self.httpd = ThreadingHTTPServer((host, int(p)), Handler)
                break
            except OSError as exc:
                last = exc
        else:
            raise InputError(None, f"cannot serve on {host}:{port if port is not None else '7000-7099'} ({last})")
        self.host, self.port = host, self.httpd.server_address[1]
        self.thread = threading.Thread(target=self.httpd.serve_forever, daemon=True)
        self.thread.start()

    @property
    def url(self) -> str:
        shown = "127.0.0.1" if self.host in ("", "0.0.0.0") else self.host
        return f"http://{shown}:{self.port}/"

    def close(self) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()
