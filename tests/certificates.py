"""A test certificate authority and a certificate it signed for localhost and 127.0.0.1, made with
the ``openssl`` command (zenoh's TLS and Dask's TLS in the tests)."""

from __future__ import annotations

import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

import pytest


@dataclass(frozen=True)
class Certificates:
    ca: Path
    """The authority's certificate (PEM): what a client trusts."""
    cert: Path
    """The certificate for CN=localhost, IP 127.0.0.1 (PEM), signed by :attr:`ca`."""
    key: Path
    """Its private key (PEM, unencrypted)."""


def make_certificates(root: Path) -> Certificates:
    """Make the authority and a localhost certificate under ``root``; skips the test without openssl."""
    if shutil.which("openssl") is None:
        pytest.skip("openssl is not installed")

    def openssl(*args: str) -> None:
        subprocess.run(["openssl", *args], cwd=root, check=True, capture_output=True, timeout=60)

    (root / "san.cnf").write_text("subjectAltName=DNS:localhost,IP:127.0.0.1\n")
    openssl("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", "ca.key", "-out", "ca.pem", "-days", "2",
            "-subj", "/CN=noe test CA")
    openssl("req", "-newkey", "rsa:2048", "-nodes", "-keyout", "node.key", "-out", "node.csr", "-subj", "/CN=localhost")
    openssl("x509", "-req", "-in", "node.csr", "-CA", "ca.pem", "-CAkey", "ca.key", "-CAcreateserial",
            "-out", "node.pem", "-days", "2", "-extfile", "san.cnf")
    return Certificates(root / "ca.pem", root / "node.pem", root / "node.key")
