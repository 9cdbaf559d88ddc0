"""The shell's access token and the headers every response carries.

Every HTTP request and every WebSocket needs the token the server was started with,
compared in constant time (:func:`hmac.compare_digest`). A client may present it as:

- ``Authorization: Bearer <token>``, on any request;
- the cookie a page load sets (``ilp_shell_<port>``: HttpOnly, SameSite=Strict, so the
  page's own fetches and WebSockets carry it and no other site's do; the port is in its name
  because a browser keeps one cookie jar for every port of a host);
- ``?token=<token>`` on a page load (any path outside ``/api/``), which then sets the cookie:
  the URL ``ilp shell`` prints, as Jupyter's; and on a WebSocket. An API request does not
  take the token from its URL (URLs end up in histories and logs).

A WebSocket whose ``Origin`` is not the server's own is refused (403): a page of another site
cannot reach the shell through the browser, token or not.

:class:`TokenAuth` is the ASGI middleware that does this; :class:`SecurityHeaders` adds to
every response ``Cache-Control: no-store``, a Content-Security-Policy that allows the page's
own origin only, and the headers that keep it out of other sites' frames and referrers. No
CORS header is ever sent, so no other origin's script can read a response.
"""

from __future__ import annotations

import hmac
import html
import json
import re
import secrets
from collections.abc import Iterable

from starlette.datastructures import MutableHeaders
from starlette.requests import HTTPConnection
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from ilp.errors import InputError

__all__ = [
    "CONTENT_SECURITY_POLICY",
    "SecurityHeaders",
    "TokenAuth",
    "check_token",
    "cookie_name",
    "is_api_path",
    "new_token",
    "send_error",
    "token_matches",
]

CONTENT_SECURITY_POLICY = (
    "default-src 'self'; base-uri 'none'; form-action 'self'; frame-ancestors 'none'; "
    "object-src 'none'"
)
"""The page's own origin only: no inline script or style, no other host, no frames."""

#: The headers of every response (SecurityHeaders).
_HEADERS = {
    "cache-control": "no-store",
    "content-security-policy": CONTENT_SECURITY_POLICY,
    "cross-origin-opener-policy": "same-origin",
    "cross-origin-resource-policy": "same-origin",
    "referrer-policy": "no-referrer",
    "x-content-type-options": "nosniff",
    "x-frame-options": "DENY",
}

#: What a token may hold: it goes into URLs, a header and a cookie unquoted.
_TOKEN = re.compile(r"[A-Za-z0-9._~-]{1,512}")
#: Bytes of randomness in a generated token (43 URL-safe characters).
_TOKEN_BYTES = 32

_NO_TOKEN = (
    "this shell needs its access token: open the URL 'ilp shell' printed (it ends in "
    "?token=...), or send the header 'Authorization: Bearer <token>'"
)
_WRONG_TOKEN = "wrong access token: use the one 'ilp shell' printed when it started"
_TOKEN_IN_API_URL = (
    "the API does not take the token in its URL: send the header 'Authorization: Bearer "
    "<token>', or open the shell's page once with ?token=... so the browser keeps a cookie"
)


def new_token() -> str:
    """A fresh access token: 32 random bytes, URL-safe base64 (43 characters)."""
    return secrets.token_urlsafe(_TOKEN_BYTES)


def check_token(token: str) -> str:
    """An access token as given (``ilp shell --token``), checked.

    Raises
    ------
    InputError
        If it is not 1 to 512 of the characters ``A-Z a-z 0-9 . _ ~ -`` (it goes into URLs
        and a cookie as it is).
    """
    if not isinstance(token, str):
        raise InputError(f"the token must be a string, got {type(token).__name__}")
    if _TOKEN.fullmatch(token) is None:
        bad = [c for c in token if _TOKEN.fullmatch(c) is None]
        got = f"it holds {bad[0]!r}" if bad else f"got {len(token)} characters"
        raise InputError(
            "the token must be 1 to 512 of the characters A-Z a-z 0-9 . _ ~ - (it goes into "
            f"URLs and a cookie as it is): {got}"
        )
    return token


def token_matches(candidate: str | None, token: str) -> bool:
    """Whether ``candidate`` is ``token``, compared in constant time."""
    if candidate is None:
        return False
    return hmac.compare_digest(candidate.encode("utf-8", "replace"), token.encode("utf-8"))


def cookie_name(scope: Scope) -> str:
    """The name of the token's cookie: ``ilp_shell_<port>`` (the port the server listens on)."""
    server = scope.get("server")
    return f"ilp_shell_{server[1]}" if server and server[1] is not None else "ilp_shell"


def is_api_path(path: str) -> bool:
    """Whether a path is the API's (``/api`` and below) rather than a page's."""
    return path == "/api" or path.startswith("/api/")


def _bearer(header: str | None) -> str | None:
    """The token of an ``Authorization: Bearer <token>`` header (the scheme in any case)."""
    if header is None:
        return None
    scheme, _, value = header.strip().partition(" ")
    return value.strip() if scheme.lower() == "bearer" else None


def _error_page(status: int, message: str) -> bytes:
    """A small HTML page for an error a person sees in the browser (no script, no style)."""
    text = html.escape(message)
    return (
        '<!doctype html><html lang="en"><head><meta charset="utf-8">'
        f"<title>ILP shell: {status}</title></head><body><h1>ILP shell</h1>"
        f"<p>{text}</p></body></html>"
    ).encode()


async def send_error(
    scope: Scope,
    receive: Receive,
    send: Send,
    status: int,
    message: str,
    headers: Iterable[tuple[str, str]] = (),
) -> None:
    """Answer a request or a WebSocket handshake with an error, at the ASGI level.

    An API request and a WebSocket get ``{"error": message}``, a page an HTML page saying
    it. A WebSocket is refused with that HTTP response where the server supports the ASGI
    denial response (uvicorn does), else closed with code 1008 (policy violation).
    """
    if scope["type"] == "http" and not is_api_path(scope["path"]):
        body, media_type = _error_page(status, message), "text/html; charset=utf-8"
    else:
        body, media_type = json.dumps({"error": message}).encode(), "application/json"
    raw = [(b"content-type", media_type.encode()), (b"content-length", str(len(body)).encode())]
    raw += [(k.lower().encode("latin-1"), v.encode("latin-1")) for k, v in headers]
    if scope["type"] == "websocket":
        connect = await receive()  # the handshake's websocket.connect comes first
        if connect["type"] != "websocket.connect":
            return  # the client went before it could be refused
        if "websocket.http.response" in scope.get("extensions", {}):
            await send({"type": "websocket.http.response.start", "status": status, "headers": raw})
            await send({"type": "websocket.http.response.body", "body": body})
        else:
            await send({"type": "websocket.close", "code": 1008, "reason": message[:120]})
        return
    await send({"type": "http.response.start", "status": status, "headers": raw})
    await send({"type": "http.response.body", "body": body})


def _same_origin(conn: HTTPConnection) -> bool:
    """Whether a WebSocket's ``Origin`` (when it has one) is the server's own."""
    origin = conn.headers.get("origin")
    if origin is None:
        return True  # not a browser's page: the token decides
    host = conn.headers.get("host")
    return host is not None and origin in (f"http://{host}", f"https://{host}")


class TokenAuth:
    """ASGI middleware: every HTTP request and WebSocket needs the access token.

    Refused: 401 with a clear message (JSON for the API and WebSockets, a page otherwise),
    ``WWW-Authenticate: Bearer``; a WebSocket from another origin, 403.

    Parameters
    ----------
    app : ASGI app
        The shell.
    token : str
        The token (:func:`check_token`).
    """

    def __init__(self, app: ASGIApp, token: str) -> None:
        self.app = app
        self.token = check_token(token)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        conn = HTTPConnection(scope)
        page_load = scope["type"] == "http" and not is_api_path(scope["path"])
        in_url = conn.query_params.getlist("token")
        url_counts = page_load or scope["type"] == "websocket"
        given = [_bearer(conn.headers.get("authorization")), conn.cookies.get(cookie_name(scope))]
        if url_counts:
            given += in_url
        # Compare every credential given, so the time taken does not say which one matched.
        matches = [token_matches(c, self.token) for c in given if c is not None]
        if not any(matches):
            if matches:
                message = _WRONG_TOKEN
            elif in_url and not url_counts:
                message = _TOKEN_IN_API_URL
            else:
                message = _NO_TOKEN
            await send_error(
                scope,
                receive,
                send,
                401,
                message,
                [("www-authenticate", 'Bearer realm="ilp-shell"')],
            )
            return
        if scope["type"] == "websocket" and not _same_origin(conn):
            await send_error(scope, receive, send, 403, "a WebSocket from another origin")
            return
        if page_load and any(token_matches(t, self.token) for t in in_url):
            send = self._setting_cookie(scope, send)
        await self.app(scope, receive, send)

    def _setting_cookie(self, scope: Scope, send: Send) -> Send:
        """``send`` with the token's cookie added to the response."""
        cookie = f"{cookie_name(scope)}={self.token}; HttpOnly; SameSite=Strict; Path=/"

        async def send_with_cookie(message: Message) -> None:
            if message["type"] == "http.response.start":
                MutableHeaders(scope=message).append("set-cookie", cookie)
            await send(message)

        return send_with_cookie


class SecurityHeaders:
    """ASGI middleware: the headers of every response (``Cache-Control: no-store``, the
    Content-Security-Policy and the others of :data:`CONTENT_SECURITY_POLICY`'s kind).

    Parameters
    ----------
    app : ASGI app
        The shell.
    """

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return

        async def send_with_headers(message: Message) -> None:
            if message["type"] in ("http.response.start", "websocket.http.response.start"):
                headers = MutableHeaders(scope=message)
                for key, value in _HEADERS.items():
                    headers[key] = value
            await send(message)

        await self.app(scope, receive, send_with_headers)
