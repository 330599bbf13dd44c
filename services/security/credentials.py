"""Credentials for every identity, made on first start in a state folder only the owner can read.

    <state>/ca/ca.pem, ca/key.pem                  the local certificate authority
    <state>/router/{ca.pem,cert.pem,key.pem,usrpwd.txt}
    <state>/identities/<identity>/{ca.pem,cert.pem,key.pem,password}   (web also has `token`)

Each identity's folder is all that process needs, and holds nothing of another identity's: compose
mounts exactly one such folder's files as a service's secrets (flat, in /run/secrets). The username
is the identity's name, the certificate's common name too, so the router's permissions name one
subject per identity whichever transport it came by. Nothing here talks to zenoh.

The state folder is `MICRON_STATE_DIR`, else `.micron/` in the checkout (ignored by git). A process
that runs with one identity's secrets only (a container) sets `MICRON_CREDENTIALS` to that folder.
"""
from __future__ import annotations

import datetime as dt
import ipaddress
import os
import secrets
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

from protocol.identities import IDENTITIES, SERVICE_IDENTITY, identity_of  # noqa: F401  (re-exported)

ROOT = Path(__file__).resolve().parents[2]

ROUTER_NAMES = ("localhost", "router", "127.0.0.1", "::1")   # what clients may call the router (compose: `router`)
CERT_DAYS = 825


class CredentialError(RuntimeError):
    """Missing or unreadable credentials; the message names the identity and the fix."""


def state_dir() -> Path:
    env = os.environ.get("MICRON_STATE_DIR")
    return Path(env).expanduser().resolve() if env else ROOT / ".micron"


@dataclass(frozen=True)
class Identity:
    name: str
    folder: Path

    @property
    def ca(self) -> Path:
        return self.folder / "ca.pem"

    @property
    def cert(self) -> Path:
        return self.folder / "cert.pem"

    @property
    def key(self) -> Path:
        return self.folder / "key.pem"

    def password(self) -> str:
        return (self.folder / "password").read_text().strip()


def identity(name: str, state: Path | None = None) -> Identity:
    """The credentials one process uses: `MICRON_CREDENTIALS` (a container's secrets) or the state folder's."""
    if name not in IDENTITIES:
        raise CredentialError(f"identity {name!r} is not one of {', '.join(IDENTITIES)}")
    flat = os.environ.get("MICRON_CREDENTIALS")
    folder = Path(flat) if flat and state is None else (state or state_dir()) / "identities" / name
    ident = Identity(name, folder)
    for f in (ident.folder / "password", ident.cert, ident.key, ident.ca):
        if not f.is_file():
            raise CredentialError(
                f"identity {name!r}: no credentials ({f} missing); `micron up` creates them in "
                f"{state or state_dir()}, or set MICRON_STATE_DIR to the folder the router uses")
    return ident


def router_folder(state: Path | None = None) -> Path:
    return (state or state_dir()) / "router"


def web_token(state: Path | None = None) -> str:
    path = (state or state_dir()) / "identities" / "web" / "token"
    flat = os.environ.get("MICRON_CREDENTIALS")
    if flat and state is None:
        path = Path(flat) / "token"
    try:
        return path.read_text().strip()
    except OSError:
        raise CredentialError(f"identity 'web': no token ({path} missing); `micron up` creates it") from None


# ---------------------------------------------------------------- creation
def ensure(state: Path | None = None, extra_names: tuple[str, ...] = ()) -> Path:
    """Create every credential once (atomically: a half-made folder is never seen); return the folder."""
    state = state or state_dir()
    if (state / "router" / "usrpwd.txt").is_file():
        _add_missing(state)
        return state
    state.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".micron-new-", dir=state.parent))   # mkdtemp: mode 0700
    try:
        _create(tmp, ROUTER_NAMES + tuple(extra_names))
        try:
            tmp.rename(state)
        except OSError:   # another process made it first, or an empty folder is in the way
            if (state / "router" / "usrpwd.txt").is_file():
                return state
            if state.is_dir() and not any(state.iterdir()):
                state.rmdir()
                tmp.rename(state)
            else:
                raise CredentialError(f"{state} exists but holds no credentials: remove it to make new ones")
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return state


def _add_missing(state: Path) -> None:
    """An identity added to the rig after the folder was made gets its credentials from the same CA."""
    missing = [n for n in IDENTITIES if not (state / "identities" / n / "password").is_file()]
    if not missing:
        return
    import fcntl
    with open(state / ".lock", "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)   # two processes starting at once add it once
        missing = [n for n in IDENTITIES if not (state / "identities" / n / "password").is_file()]
        if missing:
            _create(state, ROUTER_NAMES, only=missing)


def _write(path: Path, data: bytes | str) -> None:
    path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data.encode() if isinstance(data, str) else data)


def _create(root: Path, router_names: tuple[str, ...], only: list[str] | None = None) -> None:
    """Everything, or (`only`) those identities' credentials signed by the folder's existing CA."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    now = dt.datetime.now(dt.timezone.utc) - dt.timedelta(minutes=5)
    until = now + dt.timedelta(days=CERT_DAYS)

    def pem_key(k) -> bytes:
        return k.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                               serialization.NoEncryption())

    ca_name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "micron-laser local CA")])
    if only is not None:
        ca_key = serialization.load_pem_private_key((root / "ca" / "key.pem").read_bytes(), None)
        ca_pem = (root / "ca" / "ca.pem").read_bytes()
        ca_name = x509.load_pem_x509_certificate(ca_pem).subject
    else:
        ca_key = ec.generate_private_key(ec.SECP256R1())
    ca = None if only is not None else (x509.CertificateBuilder().subject_name(ca_name).issuer_name(ca_name).public_key(ca_key.public_key())
          .serial_number(x509.random_serial_number()).not_valid_before(now).not_valid_after(until)
          .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
          .add_extension(x509.KeyUsage(digital_signature=False, content_commitment=False, key_encipherment=False,
                                       data_encipherment=False, key_agreement=False, key_cert_sign=True,
                                       crl_sign=True, encipher_only=False, decipher_only=False), critical=True)
          .sign(ca_key, hashes.SHA256()))
    if ca is not None:
        ca_pem = ca.public_bytes(serialization.Encoding.PEM)
        _write(root / "ca" / "ca.pem", ca_pem)
        _write(root / "ca" / "key.pem", pem_key(ca_key))

    def issue(cn: str, names: tuple[str, ...], usage) -> tuple[bytes, bytes]:
        key = ec.generate_private_key(ec.SECP256R1())
        sans = []
        for n in names:
            try:
                sans.append(x509.IPAddress(ipaddress.ip_address(n)))
            except ValueError:
                sans.append(x509.DNSName(n))
        cert = (x509.CertificateBuilder().subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)]))
                .issuer_name(ca_name).public_key(key.public_key()).serial_number(x509.random_serial_number())
                .not_valid_before(now).not_valid_after(until)
                .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
                .add_extension(x509.ExtendedKeyUsage(usage), critical=False)
                .add_extension(x509.SubjectAlternativeName(sans), critical=False)
                .sign(ca_key, hashes.SHA256()))
        return cert.public_bytes(serialization.Encoding.PEM), pem_key(key)

    lines = []
    for name in (only if only is not None else IDENTITIES):
        folder = root / "identities" / name
        cert, key = issue(name, (name,), [ExtendedKeyUsageOID.CLIENT_AUTH])
        password = secrets.token_urlsafe(24)
        _write(folder / "ca.pem", ca_pem)
        _write(folder / "cert.pem", cert)
        _write(folder / "key.pem", key)
        _write(folder / "password", password + "\n")
        lines.append(f"{name}:{password}")
    if only is not None:   # the router reads its dictionary when it starts: a running one needs a restart
        with open(root / "router" / "usrpwd.txt", "a") as f:
            f.write("\n".join(lines) + "\n")
        return
    _write(root / "identities" / "web" / "token", secrets.token_urlsafe(32) + "\n")
    cert, key = issue("router", router_names, [ExtendedKeyUsageOID.SERVER_AUTH])
    _write(root / "router" / "ca.pem", ca_pem)
    _write(root / "router" / "cert.pem", cert)
    _write(root / "router" / "key.pem", key)
    _write(root / "router" / "usrpwd.txt", "\n".join(lines) + "\n")
    for d in [root, *(p for p in root.rglob("*") if p.is_dir())]:
        os.chmod(d, 0o700)


if __name__ == "__main__":   # `python -m services.security.credentials`: make them (e.g. before compose)
    folder = ensure()
    print(f"credentials in {folder} (owner only); web monitor token: {web_token(folder)}")
