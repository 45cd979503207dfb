"""The review page's HTTP server: the page, three.js from npm, the JSON API and the report's files.

Bound to 127.0.0.1 unless told otherwise. Every request must carry the session's token: in the
query (``?token=``), in the ``X-Towerscan-Token`` header, or in the cookie the page's first
request sets. The cookie is there for the browser's module imports (three.js loads its own
files by relative URL, which carry no query); it is ``SameSite=Strict`` and ``HttpOnly``, so
another web page can neither read it nor make the browser send it with a request of its own.
Without the token: 403, before anything is read.

Routes (see CONTRACTS.md, "Review server"):

``GET /`` the page · ``GET /static/<file>`` its script and style · ``GET /vendor/three/<path>``
three.js (``webreview/web/node_modules``, installed by scripts/setup.sh) · ``GET /api/cracks`` ·
``GET /api/cracks/<id>`` · ``GET /api/cracks/<id>/crops/<n>.jpg`` · ``POST /api/review/<id>`` ·
``POST /api/merge`` · ``POST /api/split`` · ``POST /api/report`` · ``GET /model.glb`` ·
``GET /report/<file>``.
"""

from __future__ import annotations

import hmac
import json
import logging
import mimetypes
import re
import secrets
import threading
from collections.abc import Callable
from http import HTTPStatus
from http.cookies import SimpleCookie
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any
from urllib.parse import parse_qs, unquote, urlsplit

from core.errors import UserError
from webreview.session import BadRequest, NotFound, ReviewSession, file_inside

log = logging.getLogger("towerscan.review")

STATIC_DIR = Path(__file__).parent / "static"
THREE_DIR = Path(__file__).parent / "web" / "node_modules" / "three"
THREE_SERVED = ("build", "examples/jsm")
"""The parts of the three package the page may load."""
TOKEN_HEADER = "X-Towerscan-Token"
TOKEN_COOKIE = "towerscan_token"
MAX_BODY_BYTES = 1 << 20
"""A review request is a few hundred bytes; anything past a megabyte is refused unread."""


def three_installed() -> bool:
    """Whether three.js is where the page loads it from."""
    return (THREE_DIR / "build" / "three.module.js").is_file()


class _Handler(BaseHTTPRequestHandler):
    server: ReviewServer
    protocol_version = "HTTP/1.1"

    def log_message(self, format: str, *args: Any) -> None:  # noqa: A002 (the base class's name)
        log.debug("review: %s %s", self.address_string(), format % args)

    # -- replies ----------------------------------------------------------------------------------------------

    def _send(self, status: int, body: bytes, content_type: str, headers: dict[str, str] | None = None) -> None:
        self.send_response(status)
        self.send_header("Content-Type", content_type)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        self.send_header("X-Content-Type-Options", "nosniff")
        for key, value in (headers or {}).items():
            self.send_header(key, value)
        self.end_headers()
        if self.command != "HEAD":
            self.wfile.write(body)

    def _json(self, status: int, document: Any) -> None:
        self._send(status, json.dumps(document, allow_nan=False).encode("utf-8"), "application/json")

    def _error(self, status: int, reason: str) -> None:
        self._json(status, {"error": reason.splitlines()[0] if reason else HTTPStatus(status).phrase})

    def _file(self, path: Path, headers: dict[str, str] | None = None) -> None:
        kind = mimetypes.guess_type(path.name)[0] or "application/octet-stream"
        if path.suffix == ".js":
            kind = "text/javascript"
        elif path.suffix == ".glb":
            kind = "model/gltf-binary"
        self._send(HTTPStatus.OK, path.read_bytes(), kind, headers)

    # -- the token --------------------------------------------------------------------------------------------

    def _token(self) -> str | None:
        query = parse_qs(urlsplit(self.path).query).get("token")
        if query:
            return query[0]
        if self.headers.get(TOKEN_HEADER):
            return self.headers[TOKEN_HEADER]
        cookie = SimpleCookie(self.headers.get("Cookie", ""))
        return cookie[TOKEN_COOKIE].value if TOKEN_COOKIE in cookie else None

    def _authorised(self) -> bool:
        token = self._token()
        return token is not None and hmac.compare_digest(token.encode(), self.server.token.encode())

    # -- dispatch ---------------------------------------------------------------------------------------------

    def do_GET(self) -> None:  # noqa: N802 (http.server's name)
        self._dispatch(self._get)

    def do_HEAD(self) -> None:  # noqa: N802
        self._dispatch(self._get)

    def do_POST(self) -> None:  # noqa: N802
        self._dispatch(self._post)

    def _dispatch(self, route: Callable[[str], None]) -> None:
        if not self._authorised():
            self._error(HTTPStatus.FORBIDDEN, "missing or wrong token: open the URL towerscan review printed")
            return
        path = unquote(urlsplit(self.path).path)
        try:
            route(path)
        except BadRequest as err:
            self._error(HTTPStatus.BAD_REQUEST, str(err))
        except NotFound as err:
            self._error(HTTPStatus.NOT_FOUND, str(err))
        except UserError as err:  # the workspace's own files are wrong (a hand-edited review.yaml, say)
            self._error(HTTPStatus.CONFLICT, str(err))
        except Exception as err:  # the server goes on; the page shows the reason
            log.exception("review: %s %s failed", self.command, path)
            self._error(HTTPStatus.INTERNAL_SERVER_ERROR, f"{type(err).__name__}: {err}")

    def _get(self, path: str) -> None:
        session = self.server.session
        if path in ("/", "/index.html"):
            cookie = f"{TOKEN_COOKIE}={self.server.token}; Path=/; HttpOnly; SameSite=Strict"
            self._file(STATIC_DIR / "index.html", {"Set-Cookie": cookie})
        elif path.startswith("/static/") and (found := file_inside(STATIC_DIR, path.removeprefix("/static/"))):
            self._file(found)
        elif path.startswith("/vendor/three/"):
            relative = path.removeprefix("/vendor/three/")
            found = file_inside(THREE_DIR, relative) if relative.startswith(THREE_SERVED) else None
            if found is None:
                raise NotFound(f"{path}: not in three.js" if three_installed() else
                               "three.js is not installed: run scripts/setup.sh")
            self._file(found)
        elif path == "/api/cracks":
            self._json(HTTPStatus.OK, session.cracks())
        elif match := re.fullmatch(r"/api/cracks/([^/]+)", path):
            self._json(HTTPStatus.OK, session.crack(match[1]))
        elif match := re.fullmatch(r"/api/cracks/([^/]+)/crops/(\d+)\.jpg", path):
            self._send(HTTPStatus.OK, session.crop(match[1], int(match[2])), "image/jpeg")
        elif path == "/model.glb":
            self._file(session.report_file("model.glb"))
        elif path.startswith("/report/"):
            self._file(session.report_file(path.removeprefix("/report/")))
        else:
            raise NotFound(f"{path}: no such page")

    def _body(self) -> Any:
        try:
            length = int(self.headers.get("Content-Length") or 0)
        except ValueError as err:
            raise BadRequest("Content-Length is not a number") from err
        if length > MAX_BODY_BYTES:
            raise BadRequest(f"the body is {length} bytes; at most {MAX_BODY_BYTES}")
        raw = self.rfile.read(length) if length else b""
        try:
            return json.loads(raw or b"{}")
        except (json.JSONDecodeError, UnicodeDecodeError) as err:
            raise BadRequest(f"the body is not JSON: {err}") from err

    def _post(self, path: str) -> None:
        session = self.server.session
        body = self._body()
        if match := re.fullmatch(r"/api/review/([^/]+)", path):
            self._json(HTTPStatus.OK, session.decide(match[1], body))
        elif path == "/api/merge":
            self._json(HTTPStatus.OK, session.merge(body))
        elif path == "/api/split":
            self._json(HTTPStatus.OK, session.split(body))
        elif path == "/api/report":
            self._json(HTTPStatus.OK, session.make_report())
        else:
            raise NotFound(f"{path}: no such action")


class ReviewServer(ThreadingHTTPServer):
    """The review of one workspace, served over HTTP with one token."""

    daemon_threads = True

    def __init__(self, session: ReviewSession, host: str = "127.0.0.1", port: int = 0,
                 token: str | None = None) -> None:
        self.session = session
        self.token = token or secrets.token_urlsafe(24)
        try:
            super().__init__((host, port), _Handler)
        except OSError as err:
            raise UserError(f"review: cannot listen on {host}:{port}: {err.strerror or err}") from err

    @property
    def url(self) -> str:
        """The page's address with the token, as printed."""
        host, port = self.server_address[:2]
        return f"http://{host}:{port}/?token={self.token}"

    def serve_in_thread(self) -> threading.Thread:
        """Serve from a background thread (tests, the screenshot script); stop with :meth:`shutdown`."""
        thread = threading.Thread(target=self.serve_forever, name="towerscan-review", daemon=True)
        thread.start()
        return thread


def review_server(workspace_dir: Path, host: str = "127.0.0.1", port: int = 0,
                  token: str | None = None) -> ReviewServer:
    """The server of ``towerscan review -w WORK/`` (not yet serving); a workspace without cracks.json, or
    without three.js installed, is a :class:`UserError`."""
    if not three_installed():
        raise UserError(f"{THREE_DIR}: three.js is not installed; run scripts/setup.sh")
    return ReviewServer(ReviewSession(Path(workspace_dir)), host, port, token)
