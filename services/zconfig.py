"""The one place Zenoh configuration is built: config file, then environment, then credentials.

MICRON_ZENOH_CONFIG   a json5 file replacing configs/zenoh/{client,router}.json5
MICRON_ZENOH_CONNECT  comma-separated endpoints a client connects to (default tcp/127.0.0.1:7447)
MICRON_ZENOH_LISTEN   comma-separated endpoints the router listens on
MICRON_IDENTITY       who a client is when the caller does not say (default `cli`)
MICRON_SECURITY       `on` (default): every client authenticates with its identity's username and
                      password, over mutual TLS on `tls/` endpoints, and the router enforces the
                      permissions generated from the graph; `off`: none of it (loopback only)

A router refuses a plain `tcp/` endpoint that is not loopback: beyond this host, only mutual TLS.
"""
from __future__ import annotations

import ipaddress
import json
import os
import socket
from pathlib import Path

import zenoh

from services.security import credentials as C

CONFIG_DIR = Path(__file__).resolve().parent.parent / "configs"
CredentialError = C.CredentialError


def _endpoints(value: str) -> str:
    return json.dumps([e.strip() for e in value.split(",") if e.strip()])


def secured() -> bool:
    return os.environ.get("MICRON_SECURITY", "on").strip().lower() not in ("off", "0", "no", "false")


def default_identity() -> str:
    return os.environ.get("MICRON_IDENTITY") or "cli"


def _get(conf: zenoh.Config, path: str):
    try:
        return json.loads(conf.get_json(path))
    except Exception:
        return None


def _list(value) -> list[str]:
    if isinstance(value, dict):   # per-mode lists
        value = value.get("router") or value.get("client") or []
    return list(value or [])


def is_loopback(endpoint: str) -> bool:
    host = endpoint.split("/", 1)[-1].split("#")[0].rsplit(":", 1)[0].strip("[]")
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def client_config(connect: str | None = None, identity: str | None = None) -> zenoh.Config:
    path = os.environ.get("MICRON_ZENOH_CONFIG") or str(CONFIG_DIR / "zenoh" / "client.json5")
    conf = zenoh.Config.from_file(path)
    connect = connect or os.environ.get("MICRON_ZENOH_CONNECT")
    if connect:
        conf.insert_json5("connect/endpoints", _endpoints(connect))
    if secured():
        ident = C.identity(identity or default_identity())
        conf.insert_json5("transport/auth/usrpwd", json.dumps({"user": ident.name, "password": ident.password()}))
        if any(e.startswith("tls/") for e in _list(_get(conf, "connect/endpoints"))):
            conf.insert_json5("transport/link/tls", json.dumps({
                "root_ca_certificate": str(ident.ca), "enable_mtls": True,
                "connect_private_key": str(ident.key), "connect_certificate": str(ident.cert)}))
    return conf


def router_config(listen: str | None = None, ns: str | None = None) -> zenoh.Config:
    path = os.environ.get("MICRON_ZENOH_ROUTER_CONFIG") or str(CONFIG_DIR / "zenoh" / "router.json5")
    conf = zenoh.Config.from_file(path)
    listen = listen or os.environ.get("MICRON_ZENOH_LISTEN")
    if listen:
        conf.insert_json5("listen/endpoints", _endpoints(listen))
    endpoints = _list(_get(conf, "listen/endpoints"))
    open_tcp = [e for e in endpoints if not e.startswith("tls/") and not is_loopback(e)]
    if open_tcp:
        raise CredentialError(f"router: {', '.join(open_tcp)} is not loopback: beyond this host only mutual TLS "
                              f"is allowed; listen on tls/{open_tcp[0].split('/', 1)[1]} instead")
    if not secured():
        return conf
    from protocol import keys as K
    from protocol import acl

    flat = os.environ.get("MICRON_CREDENTIALS")   # a container's secrets: the router's files only
    folder = Path(flat) if flat else C.router_folder(C.ensure())
    tls = any(e.startswith("tls/") for e in endpoints)
    conf.insert_json5("transport/auth/usrpwd", json.dumps({"dictionary_file": str(folder / "usrpwd.txt")}))
    if tls:
        conf.insert_json5("transport/link/tls", json.dumps({
            "root_ca_certificate": str(folder / "ca.pem"), "enable_mtls": True,
            "listen_private_key": str(folder / "key.pem"), "listen_certificate": str(folder / "cert.pem")}))
    conf.insert_json5("access_control", json.dumps(acl.access_control(ns or K.namespace(), tls)))
    return conf


def _reachable(endpoint: str) -> bool:
    host, _, port = endpoint.split("/", 1)[-1].split("#")[0].rpartition(":")
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=0.5):
            return True
    except (OSError, ValueError):
        return False


def open_client(connect: str | None = None, identity: str | None = None) -> zenoh.Session:
    """A client session as `identity`; a refusal raises CredentialError with one line that says what to do."""
    conf = client_config(connect, identity)
    try:
        return zenoh.open(conf)
    except zenoh.ZError:
        endpoints = _list(_get(conf, "connect/endpoints"))
        who = identity or default_identity()
        if not secured() or not any(_reachable(e) for e in endpoints):
            raise CredentialError(f"cannot reach a Zenoh router at {', '.join(endpoints)} (as {who!r}): nothing "
                                  f"answers there; start one (`micron up`) or set MICRON_ZENOH_CONNECT") from None
        raise CredentialError(
            f"identity {who!r}: the router at {', '.join(endpoints)} refused its credentials (password or "
            f"certificate); run with the router's state folder (MICRON_STATE_DIR, now {C.state_dir()}) or "
            f"restart the router so that both use the same") from None
