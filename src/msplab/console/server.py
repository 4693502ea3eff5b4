"""The console as a local web page: an HTTP server on 127.0.0.1 over a :class:`~msplab.console.core.Console`.

Why a page in the browser on the rig's PC rather than a terminal UI: the operator of the
thesis's lab watches strokes, valves and errors while standing at the platform, and a
browser window can be large, on a second screen, with a big emergency-stop button that a
mouse or a touch screen hits (and the Escape or space key, wherever the focus is); it needs
nothing installed beyond the standard library (``http.server``), and binding to 127.0.0.1
only keeps anyone else on the network from commanding the valves.

Routes
------
``GET /``
    The page (``page.html`` beside this module): polls the state every 200 ms.
``GET /api/state``
    :meth:`Console.snapshot` as JSON.
``POST /api/ACTION``
    Body: a JSON object of the action's arguments; runs :meth:`Console.command` and answers
    the new state, or 400 with ``{"error": ...}`` naming what was wrong.

Requests are served each in its own thread (``ThreadingHTTPServer``), so the emergency
stop never waits behind another request.
"""

from __future__ import annotations

import json
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources

from msplab.console.core import Console, ConsoleError

HOST = "127.0.0.1"
"""The only address served."""


def page() -> bytes:
    """The console page (HTML, script included)."""
    return resources.files("msplab.console").joinpath("page.html").read_bytes()


def _handler(console: Console) -> type[BaseHTTPRequestHandler]:
    class Handler(BaseHTTPRequestHandler):
        def log_message(self, *args) -> None:  # the command history is the console's log
            pass

        def _send(self, status: int, body: bytes, kind: str = "application/json") -> None:
            self.send_response(status)
            self.send_header("Content-Type", kind)
            self.send_header("Content-Length", str(len(body)))
            self.send_header("Cache-Control", "no-store")
            self.end_headers()
            self.wfile.write(body)

        def do_GET(self) -> None:
            if self.path == "/":
                self._send(200, page(), "text/html; charset=utf-8")
            elif self.path == "/api/state":
                self._send(200, json.dumps(console.snapshot()).encode())
            else:
                self._send(404, json.dumps({"error": f"no page {self.path!r}; the console serves / and /api/"}).encode())

        def do_POST(self) -> None:
            if not self.path.startswith("/api/"):
                self._send(404, json.dumps({"error": f"no route {self.path!r}; POST /api/ACTION"}).encode())
                return
            action = self.path[len("/api/"):]
            if action == "emergency_stop":  # first, before reading the body
                console.emergency_stop()
            try:
                length = int(self.headers.get("Content-Length") or 0)
                args = json.loads(self.rfile.read(length) or b"{}")
                if not isinstance(args, dict):
                    raise ConsoleError(f"{action}: the body must be a JSON object of arguments")
                state = console.command(action, **args)
            except (ConsoleError, json.JSONDecodeError) as err:
                self._send(400, json.dumps({"error": str(err)}).encode())
                return
            self._send(200, json.dumps(state).encode())

    return Handler


class ConsoleServer:
    """Serve ``console`` on http://127.0.0.1:``port`` (0: a free port) in a daemon thread.

    Attributes
    ----------
    url : str
        Where the page is.
    """

    def __init__(self, console: Console, port: int = 8765) -> None:
        self.console = console
        self.httpd = ThreadingHTTPServer((HOST, port), _handler(console))
        self.httpd.daemon_threads = True
        self.url = f"http://{HOST}:{self.httpd.server_address[1]}/"
        self._thread = threading.Thread(target=self.httpd.serve_forever, name="msplab-console-http", daemon=True)

    def start(self) -> "ConsoleServer":
        """Start serving."""
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop serving (the console stays as it is)."""
        self.httpd.shutdown()
        self.httpd.server_close()

    def __enter__(self) -> "ConsoleServer":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
