"""OPC UA application trust: which client applications the server accepts, as a PKI folder.

The layout other OPC UA stacks keep (open62541, the OPC Foundation's .NET stack, Prosys,
Unified Automation):

    pki/trusted/certs/   client certificates (DER or PEM) trusted one by one, or CA certificates
                         whose issued client certificates are trusted
    pki/trusted/crl/     revocation lists of those CAs
    pki/rejected/certs/  certificates of clients that were refused as untrusted, for an
                         operator to review (`robot-phm opcua-trust PKI CERT` trusts one)
    pki/revoked/certs/   certificates an operator revoked (`--revoke`): refused from then on

A client's certificate is checked at every session: its validity period, that its subject
alternative name holds the application URI the client states, that it was not revoked, and that
it is trusted (in trusted/certs itself, or issued by a CA there and not in its CRL). The folder is
read at each check, so `opcua-trust` takes effect without a restart.
"""

from __future__ import annotations

import hashlib
import shutil
import threading
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives.serialization import Encoding

FOLDERS = ("trusted/certs", "trusted/crl", "rejected/certs", "revoked/certs")
CERT_SUFFIXES = {".der", ".pem", ".crt", ".cer"}


def load_certificate(path) -> x509.Certificate:
    """Return the certificate in a DER or PEM file; a clear error otherwise."""
    data = Path(path).read_bytes()
    try:
        if b"-----BEGIN CERTIFICATE-----" in data:
            return x509.load_pem_x509_certificate(data)
        return x509.load_der_x509_certificate(data)
    except ValueError as exc:
        raise ValueError(f"{path}: not an X.509 certificate (DER or PEM): {exc}") from None


def thumbprint(cert: x509.Certificate) -> str:
    """Return the SHA-1 thumbprint (hex) OPC UA names certificates by."""
    return hashlib.sha1(cert.public_bytes(Encoding.DER)).hexdigest()


def subject_name(cert: x509.Certificate) -> str:
    names = cert.subject.get_attributes_for_oid(x509.NameOID.COMMON_NAME)
    return str(names[0].value) if names else cert.subject.rfc4514_string()


def application_uris(cert: x509.Certificate) -> list[str]:
    try:
        san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    except x509.ExtensionNotFound:
        return []
    return list(san.get_values_for_type(x509.UniformResourceIdentifier))


def _file_name(cert: x509.Certificate) -> str:
    safe = "".join(c if c.isalnum() or c in "-_." else "_" for c in subject_name(cert))[:40]
    return f"{safe} [{thumbprint(cert)}].der"


@dataclass(frozen=True)
class Refusal(Exception):
    """Why a client's certificate is refused: `code` the OPC UA status, `reason` for people."""

    code: str
    reason: str

    def __str__(self) -> str:
        return f"{self.code}: {self.reason}"


class TrustList:
    """A PKI folder (created if missing) and the checks of a client application's certificate."""

    def __init__(self, folder):
        self.folder = Path(folder)
        for sub in FOLDERS:
            (self.folder / sub).mkdir(parents=True, exist_ok=True)
        self._lock = threading.Lock()
        self.refused: list[str] = []           # the latest refusals' reasons, newest last

    def _certificates(self, sub: str) -> list[tuple[Path, x509.Certificate]]:
        out = []
        for path in sorted((self.folder / sub).iterdir()):
            if path.suffix.lower() in CERT_SUFFIXES and path.is_file():
                try:
                    out.append((path, load_certificate(path)))
                except ValueError:
                    continue                    # listed as unreadable by `entries`
        return out

    def _revoked_serials(self) -> dict[int, str]:
        """Return {serial: CRL file} over the CRLs in trusted/crl (of the CAs trusted)."""
        out = {}
        for path in sorted((self.folder / "trusted/crl").iterdir()):
            data = path.read_bytes()
            try:
                crl = (x509.load_pem_x509_crl(data) if b"-----BEGIN" in data
                       else x509.load_der_x509_crl(data))
            except ValueError:
                continue
            for revoked in crl:
                out[revoked.serial_number] = path.name
        return out

    def check(self, cert: x509.Certificate, application_uri: str,
              now: datetime | None = None) -> None:
        """Raise Refusal naming why a client's certificate is not accepted; return if it is."""
        now = now or datetime.now(timezone.utc)
        who = f"{subject_name(cert)} [{thumbprint(cert)}]"
        if cert.not_valid_after_utc < now:
            raise Refusal("BadCertificateTimeInvalid", f"{who} expired on "
                                                       f"{cert.not_valid_after_utc:%Y-%m-%d}")
        if cert.not_valid_before_utc > now:
            raise Refusal("BadCertificateTimeInvalid", f"{who} is not valid before "
                                                       f"{cert.not_valid_before_utc:%Y-%m-%d}")
        uris = application_uris(cert)
        if application_uri not in uris:
            raise Refusal("BadCertificateUriInvalid",
                          f"{who} is for {', '.join(uris) or 'no application URI'}, the client "
                          f"says it is {application_uri!r}")
        mine = thumbprint(cert)
        if any(thumbprint(c) == mine for _, c in self._certificates("revoked/certs")):
            raise Refusal("BadCertificateRevoked", f"{who} was revoked (in revoked/certs)")
        trusted = self._certificates("trusted/certs")
        if any(thumbprint(c) == mine for _, c in trusted):
            return
        issuers = [c for _, c in trusted if c.subject == cert.issuer and _signed_by(cert, c)]
        if issuers:
            crl = self._revoked_serials().get(cert.serial_number)
            if crl is not None:
                raise Refusal("BadCertificateRevoked", f"{who} is revoked by {crl}")
            return
        self._reject(cert)
        raise Refusal("BadCertificateUntrusted",
                      f"{who} is not trusted; it is in {self.folder / 'rejected/certs'}: trust "
                      f"it with `robot-phm opcua-trust {self.folder} "
                      f"\"{self.folder / 'rejected/certs' / _file_name(cert)}\"`")

    def _reject(self, cert: x509.Certificate) -> None:
        path = self.folder / "rejected/certs" / _file_name(cert)
        if not path.exists():
            path.write_bytes(cert.public_bytes(Encoding.DER))

    def note_refusal(self, refusal: Refusal) -> None:
        with self._lock:
            self.refused = (self.refused + [str(refusal)])[-20:]

    # --- what an operator does --------------------------------------------------------------
    def find(self, what: str) -> Path:
        """Return the file of a certificate given as a path or a thumbprint (any folder)."""
        path = Path(what)
        if path.is_file():
            return path
        for sub in ("rejected/certs", "trusted/certs", "revoked/certs"):
            for file, cert in self._certificates(sub):
                if thumbprint(cert).startswith(what.lower()) and len(what) >= 8:
                    return file
        raise ValueError(f"{what}: no such certificate file, nor a thumbprint in {self.folder}")

    def _move(self, what: str, to: str, out_of: tuple[str, ...]) -> Path:
        """Put a certificate (file or thumbprint) into folder `to`, out of the `out_of` ones."""
        cert = load_certificate(self.find(what))
        target = self.folder / to / _file_name(cert)
        target.write_bytes(cert.public_bytes(Encoding.DER))
        for sub in out_of:
            for file, other in self._certificates(sub):
                if thumbprint(other) == thumbprint(cert):
                    file.unlink()
        return target

    def trust(self, what: str) -> Path:
        """Put a certificate into trusted/certs (moved out of rejected/ or revoked/)."""
        return self._move(what, "trusted/certs", ("rejected/certs", "revoked/certs"))

    def revoke(self, what: str) -> Path:
        """Move a certificate out of trusted/certs into revoked/certs: refused from now on."""
        return self._move(what, "revoked/certs", ("trusted/certs",))

    def entries(self) -> list[dict]:
        """Return every certificate of the folder: where, who, thumbprint, validity, URIs."""
        out = []
        for sub in ("trusted/certs", "rejected/certs", "revoked/certs"):
            for path in sorted((self.folder / sub).iterdir()):
                if path.suffix.lower() not in CERT_SUFFIXES:
                    continue
                try:
                    cert = load_certificate(path)
                except ValueError as exc:
                    out.append({"folder": sub.split("/")[0], "file": path.name,
                                "problem": str(exc)})
                    continue
                out.append({"folder": sub.split("/")[0], "file": path.name,
                            "subject": subject_name(cert), "thumbprint": thumbprint(cert),
                            "not_before": f"{cert.not_valid_before_utc:%Y-%m-%d}",
                            "not_after": f"{cert.not_valid_after_utc:%Y-%m-%d}",
                            "uris": application_uris(cert)})
        return out


def _signed_by(cert: x509.Certificate, issuer: x509.Certificate) -> bool:
    """Return whether `issuer` (a CA: basicConstraints ca=true) signed `cert`."""
    try:
        if not issuer.extensions.get_extension_for_class(x509.BasicConstraints).value.ca:
            return False
        cert.verify_directly_issued_by(issuer)
        return True
    except (x509.ExtensionNotFound, ValueError, TypeError):
        return False
    except Exception:                 # noqa: BLE001 - InvalidSignature and the like: not signed
        return False


RENEW_DAYS = 30


def needs_renewal(cert_file, now: datetime | None = None, days: int = RENEW_DAYS) -> bool:
    """Return whether the server's own certificate expires within `days` (or is unreadable)."""
    now = now or datetime.now(timezone.utc)
    try:
        cert = load_certificate(cert_file)
    except (OSError, ValueError):
        return True
    return (cert.not_valid_after_utc - now).days < days


def remove_for_renewal(cert_file) -> None:
    """Move an expiring server certificate aside (kept as .old) so a new one is made."""
    path = Path(cert_file)
    if path.exists():
        shutil.move(str(path), str(path.with_suffix(path.suffix + ".old")))
