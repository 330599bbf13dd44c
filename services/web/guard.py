"""Who may use the web monitor: a token, the right Host, the page's own Origin (no zenoh, no FastAPI).

The monitor can start and abort sessions, so it is guarded as a notebook server is:
- a token, made with the identities (services/security/credentials.py) and printed by `micron up` as
  http://127.0.0.1:8080/?token=...; the page's first load trades it for a cookie (HttpOnly,
  SameSite=Strict, so another site's page never sends it) and drops it from the address bar. Scripts
  may send `Authorization: Bearer <token>` instead. Without either: 401.
- the Host header must name this machine (or MICRON_WEB_ALLOWED_HOSTS): a page of another site that
  a DNS trick points at 127.0.0.1 still says its own name there (DNS rebinding): 403.
- a request that changes something (POST) and the WebSocket must come from the page's own Origin,
  and a POST must be JSON: an HTML form of another site can send only urlencoded, multipart or
  text/plain, so a cross-site form post is refused (415) even before its Origin is (403).
"""
from __future__ import annotations

import hmac
from dataclasses import dataclass, field
from http.cookies import SimpleCookie
from urllib.parse import parse_qs, urlsplit

COOKIE = "micron_token"
LOOPBACK_NAMES = ("127.0.0.1", "localhost", "::1")


@dataclass(frozen=True)
class Verdict:
    status: int          # 0: let it through
    reason: str = ""
    set_cookie: bool = False   # the request carried the token in its URL: answer with the cookie


OK = Verdict(0)


@dataclass(frozen=True)
class Guard:
    token: str | None                      # None: no token asked (security off)
    allowed_hosts: tuple[str, ...] = field(default=LOOPBACK_NAMES)

    def check(self, kind: str, method: str, path: str, query: str, headers: dict[str, str]) -> Verdict:
        """kind: "http" or "websocket"; headers: lower-case names."""
        host = headers.get("host", "")
        hostname = (urlsplit(f"//{host}").hostname or "").lower()
        if hostname not in self.allowed_hosts:
            return Verdict(403, f"Host {host!r} is not this monitor's (allowed: {', '.join(self.allowed_hosts)}; "
                                f"add yours to MICRON_WEB_ALLOWED_HOSTS)")
        changes = kind == "websocket" or method not in ("GET", "HEAD", "OPTIONS")
        if changes:
            origin = headers.get("origin")
            if kind == "websocket" or origin is not None:
                ok = origin is not None and (urlsplit(origin).hostname or "").lower() in self.allowed_hosts \
                    and urlsplit(origin).netloc.lower() == host.lower()
                if not ok:
                    return Verdict(403, f"Origin {origin!r} is not this page's")
            site = headers.get("sec-fetch-site")
            if site is not None and site not in ("same-origin", "none"):
                return Verdict(403, f"a {site} request may not change anything")
            if kind == "http" and method == "POST":
                ctype = headers.get("content-type", "").split(";")[0].strip().lower()
                if ctype != "application/json":
                    return Verdict(415, "the body must be application/json (a form post is refused)")
        if self.token is None:
            return OK
        url_token = (parse_qs(query).get("token") or [""])[0]
        if url_token and hmac.compare_digest(url_token, self.token):
            return Verdict(0, set_cookie=kind == "http" and method == "GET")
        auth = headers.get("authorization", "")
        if auth.lower().startswith("bearer ") and hmac.compare_digest(auth[7:].strip(), self.token):
            return OK
        cookie = SimpleCookie()
        try:
            cookie.load(headers.get("cookie", ""))
        except Exception:
            pass
        if COOKIE in cookie and hmac.compare_digest(cookie[COOKIE].value, self.token):
            return OK
        return Verdict(401, "open the address `micron up` printed (it ends in ?token=...), or send "
                            "Authorization: Bearer <token> (the token is identities/web/token in the state folder)")


class GuardMiddleware:
    """ASGI: every HTTP request and WebSocket passes the guard first."""

    def __init__(self, app, guard: Guard):
        self.app, self.guard = app, guard

    async def __call__(self, scope, receive, send):
        if scope["type"] not in ("http", "websocket"):
            return await self.app(scope, receive, send)
        headers = {k.decode("latin-1").lower(): v.decode("latin-1") for k, v in scope.get("headers", [])}
        v = self.guard.check(scope["type"], scope.get("method", "GET"), scope.get("path", ""),
                             scope.get("query_string", b"").decode("latin-1"), headers)
        if v.status:
            if scope["type"] == "websocket":
                await send({"type": "websocket.close", "code": 1008, "reason": v.reason[:120]})
                return
            body = f"{v.status}: {v.reason}\n".encode()
            await send({"type": "http.response.start", "status": v.status,
                        "headers": [(b"content-type", b"text/plain; charset=utf-8"),
                                    (b"content-length", str(len(body)).encode())]})
            await send({"type": "http.response.body", "body": body})
            return
        if v.set_cookie:   # trade the URL's token for a cookie and a clean address
            cookie = f"{COOKIE}={self.guard.token}; HttpOnly; SameSite=Strict; Path=/"
            await send({"type": "http.response.start", "status": 303,
                        "headers": [(b"location", scope.get("path", "/").encode() or b"/"),
                                    (b"set-cookie", cookie.encode()), (b"content-length", b"0"),
                                    (b"cache-control", b"no-store")]})
            await send({"type": "http.response.body", "body": b""})
            return
        return await self.app(scope, receive, send)
