"""Certificates for the secure profile's optional mutual TLS, made with the ``openssl`` command.

(The ``cryptography`` package is not a dependency of lasernav; openssl is on every Linux
image we target, the Raspberry Pi included.) One private CA signs the router's server
certificate (subject alternative names: the router's host names / addresses) and one
client certificate per role (common name = the role). Keys are EC P-256, PKCS#8, mode 0600.
"""

from __future__ import annotations

import ipaddress
import os
import secrets
import shutil
import subprocess
import tempfile
from pathlib import Path

DAYS = 3650


class TlsError(RuntimeError):
    """openssl is missing or failed."""


def _openssl(*args: str) -> None:
    exe = shutil.which("openssl")
    if exe is None:
        raise TlsError("mTLS needs the `openssl` command (apt-get install openssl); or leave out --tls")
    out = subprocess.run([exe, *args], capture_output=True, text=True)
    if out.returncode != 0:
        raise TlsError(f"openssl {args[0]} failed: {out.stderr.strip().splitlines()[-1] if out.stderr else out.returncode}")


def _key(path: Path) -> None:
    _openssl("genpkey", "-algorithm", "EC", "-pkeyopt", "ec_paramgen_curve:P-256", "-out", str(path))
    os.chmod(path, 0o600)


def make_ca(directory: Path) -> tuple[Path, Path]:
    """``ca.pem`` and ``ca.key`` in ``directory``."""
    key, cert = directory / "ca.key", directory / "ca.pem"
    _key(key)
    _openssl("req", "-x509", "-new", "-key", str(key), "-out", str(cert), "-days", str(DAYS), "-subj",
             "/CN=lasernav-ca", "-addext", "basicConstraints=critical,CA:TRUE",
             "-addext", "keyUsage=critical,keyCertSign,cRLSign")
    return cert, key


def make_cert(directory: Path, name: str, ca: tuple[Path, Path], hosts: tuple[str, ...] = (),
              server: bool = False) -> tuple[Path, Path]:
    """``{name}.pem`` / ``{name}.key`` signed by ``ca``; ``hosts`` become subject alternative names."""
    key, cert, csr = directory / f"{name}.key", directory / f"{name}.pem", directory / f"{name}.csr"
    _key(key)
    _openssl("req", "-new", "-key", str(key), "-out", str(csr), "-subj", f"/CN={name}")
    sans = []
    for host in hosts or (name,):
        try:
            ipaddress.ip_address(host)
            sans.append(f"IP:{host}")
        except ValueError:
            sans.append(f"DNS:{host}")
    usage = "serverAuth" if server else "clientAuth"
    with tempfile.NamedTemporaryFile("w", suffix=".ext", delete=False) as ext:
        ext.write(f"subjectAltName={','.join(sans)}\nextendedKeyUsage={usage}\n"
                  "basicConstraints=CA:FALSE\nkeyUsage=digitalSignature,keyEncipherment\n")
    try:
        _openssl("x509", "-req", "-in", str(csr), "-CA", str(ca[0]), "-CAkey", str(ca[1]), "-set_serial", str(secrets.randbits(63)),
                 "-out", str(cert), "-days", str(DAYS), "-extfile", ext.name)
    finally:
        os.unlink(ext.name)
        csr.unlink(missing_ok=True)
    return cert, key
