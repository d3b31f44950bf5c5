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
it is trusted: in trusted/certs itself (the same certificate, byte for byte), or issued by a CA
there (valid now, allowed to sign certificates) whose CRL is in trusted/crl, signed by that CA,
current (thisUpdate <= now <= nextUpdate), and does not list it. Revocation fails closed: a CA
without a current CRL refuses what it issued (unless the settings accept a CA without one), and
an unreadable file in trusted/crl or revoked/certs refuses what it could concern. The folder is
read at each check, so `opcua-trust` takes effect without a restart. An operator names a
certificate by its file or by its exact identity: a full SHA-1 or SHA-256 thumbprint, or a
prefix of at least 16 hex digits that matches one certificate only. rejected/certs keeps at
most MAX_REJECTED certificates and MAX_REJECTED_BYTES, the oldest removed (and counted).
"""

from __future__ import annotations

import hashlib
import shutil
import threading
from datetime import datetime, timezone
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives.serialization import Encoding

FOLDERS = ("trusted/certs", "trusted/crl", "rejected/certs", "revoked/certs")
CERT_SUFFIXES = {".der", ".pem", ".crt", ".cer"}
MIN_PREFIX = 16                  # hex digits of a thumbprint prefix (64 bits: not ground)
MAX_REJECTED, MAX_REJECTED_BYTES = 100, 1_000_000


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


def sha256_thumbprint(cert: x509.Certificate) -> str:
    """Return the SHA-256 thumbprint (hex): the identity to compare by."""
    return hashlib.sha256(cert.public_bytes(Encoding.DER)).hexdigest()


def describe(cert: x509.Certificate) -> str:
    """Say who a certificate is, for an operator about to trust or revoke it."""
    return (f"{subject_name(cert)} ({', '.join(application_uris(cert)) or 'no application URI'})"
            f", valid {cert.not_valid_before_utc:%Y-%m-%d} to {cert.not_valid_after_utc:%Y-%m-%d}"
            f", issued by {cert.issuer.rfc4514_string()}, SHA-1 {thumbprint(cert)}, SHA-256 "
            f"{sha256_thumbprint(cert)}")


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


class Refusal(Exception):
    """Why a client's certificate is refused: `code` the OPC UA status, `reason` for people."""

    def __init__(self, code: str, reason: str):
        super().__init__(code, reason)
        self.code, self.reason = code, reason

    def __str__(self) -> str:
        return f"{self.code}: {self.reason}"


class TrustList:
    """A PKI folder (created if missing) and the checks of a client application's certificate."""

    def __init__(self, folder, *, ca_without_crl: bool = False,
                 max_rejected: int = MAX_REJECTED, max_rejected_bytes: int = MAX_REJECTED_BYTES):
        self.folder = Path(folder)
        for sub in FOLDERS:
            (self.folder / sub).mkdir(parents=True, exist_ok=True)
        self.ca_without_crl = ca_without_crl
        self.max_rejected, self.max_rejected_bytes = max_rejected, max_rejected_bytes
        self._lock = threading.Lock()
        self.refused: list[str] = []           # the latest refusals' reasons, newest last
        self.refusals = 0                       # every refusal since the start
        self.rejected_removed = 0               # old rejected/ certificates removed for room

    def _certificates(self, sub: str, *, strict: bool = False
                      ) -> list[tuple[Path, x509.Certificate]]:
        """The certificates of a folder; strict: an unreadable one is a Refusal (fail closed)."""
        out = []
        for path in sorted((self.folder / sub).iterdir()):
            if path.suffix.lower() in CERT_SUFFIXES and path.is_file():
                try:
                    out.append((path, load_certificate(path)))
                except (OSError, ValueError) as exc:
                    if strict:
                        raise Refusal("BadCertificateRevocationUnknown",
                                      f"{sub}/{path.name} cannot be read ({exc}); every client "
                                      "is refused until it is fixed or removed") from None
                    continue                    # listed as unreadable by `entries`
        return out

    def _revoked_by(self, ca: x509.Certificate, cert: x509.Certificate, who: str,
                    now: datetime) -> None:
        """Raise Refusal unless `ca`'s current, verified CRL is in trusted/crl and does not list
        `cert` (or the settings accept a CA without a CRL and none of its is there)."""
        found, unreadable = [], []
        for path in sorted((self.folder / "trusted/crl").iterdir()):
            if not path.is_file():
                continue
            try:
                data = path.read_bytes()
                crl = (x509.load_pem_x509_crl(data) if b"-----BEGIN" in data
                       else x509.load_der_x509_crl(data))
            except (OSError, ValueError):
                unreadable.append(path.name)
                continue
            if crl.issuer == ca.subject and crl.is_signature_valid(ca.public_key()):
                found.append((path.name, crl))
        ca_name = subject_name(ca)
        if unreadable:
            raise Refusal("BadCertificateRevocationUnknown",
                          f"{who}: trusted/crl/{unreadable[0]} cannot be read, so its revocation "
                          f"by CA {ca_name} is unknown; fix or remove the file")
        if not found:
            if self.ca_without_crl:
                return
            raise Refusal("BadCertificateRevocationUnknown",
                          f"{who}: no CRL of CA {ca_name} signed by it in trusted/crl (put the "
                          "CA's CRL there, or set ca_without_crl to accept its certificates "
                          "without one)")
        name, crl = max(found, key=lambda f: f[1].last_update_utc)
        if crl.last_update_utc > now or crl.next_update_utc is None or crl.next_update_utc < now:
            until = (f"{crl.next_update_utc:%Y-%m-%d %H:%M}" if crl.next_update_utc is not None
                     else "no nextUpdate")
            raise Refusal("BadCertificateRevocationUnknown",
                          f"{who}: CA {ca_name}'s CRL {name} is not current (thisUpdate "
                          f"{crl.last_update_utc:%Y-%m-%d %H:%M}, nextUpdate {until}); "
                          "put its new CRL in trusted/crl")
        if crl.get_revoked_certificate_by_serial_number(cert.serial_number) is not None:
            raise Refusal("BadCertificateRevoked", f"{who} is revoked by {name}")

    def check(self, cert: x509.Certificate, application_uri: str | None,
              now: datetime | None = None) -> None:
        """Raise Refusal naming why a client's certificate is not accepted; return if it is.
        `application_uri`: what the client says it is (None: any URI the certificate holds)."""
        now = now or datetime.now(timezone.utc)
        who = f"{subject_name(cert)} [{thumbprint(cert)}]"
        if cert.not_valid_after_utc < now:
            raise Refusal("BadCertificateTimeInvalid", f"{who} expired on "
                                                       f"{cert.not_valid_after_utc:%Y-%m-%d}")
        if cert.not_valid_before_utc > now:
            raise Refusal("BadCertificateTimeInvalid", f"{who} is not valid before "
                                                       f"{cert.not_valid_before_utc:%Y-%m-%d}")
        uris = application_uris(cert)
        if application_uri is None and not uris:       # a session moved to a new channel
            raise Refusal("BadCertificateUriInvalid", f"{who} holds no application URI")
        if application_uri is not None and application_uri not in uris:
            raise Refusal("BadCertificateUriInvalid",
                          f"{who} is for {', '.join(uris) or 'no application URI'}, the client "
                          f"says it is {application_uri!r}")
        mine = sha256_thumbprint(cert)
        if any(sha256_thumbprint(c) == mine
               for _, c in self._certificates("revoked/certs", strict=True)):
            raise Refusal("BadCertificateRevoked", f"{who} was revoked (in revoked/certs)")
        trusted = self._certificates("trusted/certs")
        if any(sha256_thumbprint(c) == mine for _, c in trusted):
            return
        issuers = [c for _, c in trusted if c.subject == cert.issuer and _signed_by(cert, c)]
        if issuers:
            problems = {id(ca): _ca_problem(ca, now) for ca in issuers}
            usable = [ca for ca in issuers if not problems[id(ca)]]
            if not usable:
                raise Refusal("BadCertificateIssuerUseNotAllowed",
                              f"{who}: {problems[id(issuers[0])]}")
            self._revoked_by(usable[0], cert, who, now)
            return
        self._reject(cert)
        raise Refusal("BadCertificateUntrusted",
                      f"{who} is not trusted; it is in {self.folder / 'rejected/certs'}: trust "
                      f"it with `robot-phm opcua-trust {self.folder} "
                      f"\"{self.folder / 'rejected/certs' / _file_name(cert)}\"`")

    def _reject(self, cert: x509.Certificate) -> None:
        """Keep a refused certificate for review; the oldest go when rejected/ is full."""
        folder = self.folder / "rejected/certs"
        path = folder / _file_name(cert)
        with self._lock:
            if not path.exists():
                path.write_bytes(cert.public_bytes(Encoding.DER))
            files = sorted((f for f in folder.iterdir() if f.is_file()),
                           key=lambda f: f.stat().st_mtime_ns)
            total = sum(f.stat().st_size for f in files)
            while files and (len(files) > self.max_rejected or total > self.max_rejected_bytes):
                oldest = files.pop(0)
                total -= oldest.stat().st_size
                oldest.unlink()
                self.rejected_removed += 1

    def note_refusal(self, refusal: Refusal) -> None:
        with self._lock:
            self.refused = (self.refused + [str(refusal)])[-20:]
            self.refusals += 1

    # --- what an operator does --------------------------------------------------------------
    def find(self, what: str) -> x509.Certificate:
        """Return the certificate given as a file, or by its exact identity in the folder: a
        full SHA-1 or SHA-256 thumbprint, or a prefix of >= MIN_PREFIX hex digits that matches
        one certificate only (a ValueError says why not)."""
        path = Path(what)
        if path.is_file():
            return load_certificate(path)
        digits = what.lower().replace(":", "").replace(" ", "")
        if not digits or any(c not in "0123456789abcdef" for c in digits):
            raise ValueError(f"{what}: no such certificate file, and not a thumbprint (hex)")
        if len(digits) < MIN_PREFIX:
            raise ValueError(f"{what}: {len(digits)} hex digits; name a certificate by its "
                             f"file, its full thumbprint or at least {MIN_PREFIX} hex digits "
                             "of it (`--list` shows them)")
        matches = {}
        for sub in ("rejected/certs", "trusted/certs", "revoked/certs"):
            for _, cert in self._certificates(sub):
                if (thumbprint(cert).startswith(digits)
                        or sha256_thumbprint(cert).startswith(digits)):
                    matches[sha256_thumbprint(cert)] = cert
        if not matches:
            raise ValueError(f"{what}: no certificate in {self.folder} has this thumbprint")
        if len(matches) > 1:
            raise ValueError(f"{what}: {len(matches)} certificates start with it ("
                             + "; ".join(describe(c) for c in matches.values())
                             + "); give more digits")
        return next(iter(matches.values()))

    def _move(self, cert: x509.Certificate, to: str, out_of: tuple[str, ...]) -> Path:
        """Put a certificate into folder `to`, out of the `out_of` ones."""
        target = self.folder / to / _file_name(cert)
        target.write_bytes(cert.public_bytes(Encoding.DER))
        for sub in out_of:
            for file, other in self._certificates(sub):
                if sha256_thumbprint(other) == sha256_thumbprint(cert):
                    file.unlink()
        return target

    def trust(self, what) -> Path:
        """Put a certificate (one, or what `find` takes) into trusted/certs (out of rejected/
        and revoked/); a self-signed one must verify against its own key."""
        cert = what if isinstance(what, x509.Certificate) else self.find(what)
        if cert.issuer == cert.subject:
            try:
                cert.verify_directly_issued_by(cert)
            except Exception as exc:          # noqa: BLE001 - InvalidSignature and the like
                raise ValueError(f"{describe(cert)}: its self-signature does not verify "
                                 f"({type(exc).__name__}); not trusted") from None
        return self._move(cert, "trusted/certs", ("rejected/certs", "revoked/certs"))

    def revoke(self, what) -> Path:
        """Move a certificate (one, or what `find` takes) out of trusted/certs into
        revoked/certs: refused from now on."""
        cert = what if isinstance(what, x509.Certificate) else self.find(what)
        return self._move(cert, "revoked/certs", ("trusted/certs",))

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
                            "sha256": sha256_thumbprint(cert),
                            "not_before": f"{cert.not_valid_before_utc:%Y-%m-%d}",
                            "not_after": f"{cert.not_valid_after_utc:%Y-%m-%d}",
                            "uris": application_uris(cert)})
        return out


def _ca_problem(ca: x509.Certificate, now: datetime) -> str:
    """Say why a trusted CA may not vouch for what it issued now ("" when it may)."""
    name = subject_name(ca)
    if not ca.not_valid_before_utc <= now <= ca.not_valid_after_utc:
        return (f"CA {name} is valid {ca.not_valid_before_utc:%Y-%m-%d} to "
                f"{ca.not_valid_after_utc:%Y-%m-%d}, not now")
    try:
        usage = ca.extensions.get_extension_for_class(x509.KeyUsage).value
    except x509.ExtensionNotFound:
        return f"CA {name} has no key usage extension (keyCertSign needed)"
    if not usage.key_cert_sign:
        return f"CA {name}'s key usage does not allow signing certificates (keyCertSign)"
    return ""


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
