"""The health figures on OPC UA (asyncua), secured by default and read-only for clients.

Address space: Objects / RobotPHM / <robot id> / {Health, Accuracy, Joints / Joint1..6, Change,
RemainingLife, Inputs, ActiveModel, Check, Conditions}; numbers are Double (nan when not known
yet) with EngineeringUnits (UNECE codes: m, rad, h, s, degC, K/h, kg), levels Int32 (0 OK, 1 WARN, 2 ERROR, 3 STALE) beside their names.
A dashboard subscribes to data changes; values change when the estimator's diagnostics do.

Security: only Basic256Sha256 with Sign & Encrypt; the server's certificate and key are created
on first start (self-signed, one year) at the configured paths, and a new certificate is made at
a start within 30 days of the old one's end; a client application is accepted only when its
certificate is in the trust list (opcua_trust.py: a PKI folder, refused ones kept for review),
and the certificate judged is the one its secure channel was opened with (the key that signs and
decrypts its messages): CreateSession must name that same certificate, and ActivateSession judges
it again (asyncua by itself checks only what CreateSession names, when it names one);
user names with PBKDF2 password hashes come from a users file (`robot-phm opcua-user` writes
one; read again when it changes, and a server whose file does not exist yet runs and refuses
every login); anonymous access only when the configuration turns it on. Every variable is
read-only for clients.

The server runs its asyncio loop in a thread of its own (OpcUaThread), so that a ROS node (or
anything else) hands it snapshots of the HealthBoard without knowing about asyncio.

Over 450 lines: the session checks that bind a session to its channel sit beside the server
they hook into, on purpose, so that a reviewer reads what asyncua is made to do in one place;
the users file (hashing, UsersFile) is the part to move out when this grows again.
"""

from __future__ import annotations

import asyncio
import contextvars
import hashlib
import hmac
import logging
import math
import os
import secrets
import socket
import threading
from dataclasses import dataclass
from pathlib import Path

from ..io.config_file import ConfigError, load_yaml
from .health_view import (ACCURACY, ACTIVE, CHANGE, CHECK, CONDITIONS, INPUTS, JOINT, JOINTS,
                          LEVELS, LIFE, RobotHealth)
from .opcua_trust import Refusal, TrustList, load_certificate, needs_renewal, remove_for_renewal

_log = logging.getLogger("robot_phm.opcua")

USERS_FORMAT = "robot_phm.opcua_users"
NAMESPACE = "urn:robot_phm:health"                 # the figures' namespace (look its index up)
APPLICATION_URI = "urn:robot_phm:health:server"
HASH_ITERATIONS = 100_000
# UNECE Recommendation 20 codes, as OPC UA Part 8 asks for EUInformation.
_UNITS = {"m": (5067858, "m", "metre"), "rad": (4405297, "rad", "radian"),
          "h": (4740434, "h", "hour"), "s": (5457219, "s", "second"),
          "degC": (4408652, "\u00b0C", "degree Celsius"),          # UNECE CEL
          "K/h": (4600112, "K/h", "kelvin per hour"),             # UNECE F10
          "kg": (4933453, "kg", "kilogram")}                      # UNECE KGM
_UNITS_URI = "http://www.opcfoundation.org/UA/units/un/cefact"


def hash_password(password: str, *, iterations: int = HASH_ITERATIONS) -> str:
    """Return 'pbkdf2_sha256$iterations$salt$hash' (hex) for a users file."""
    if not password:
        raise ValueError("an empty password is not a password")
    salt = secrets.token_bytes(16)
    digest = hashlib.pbkdf2_hmac("sha256", password.encode(), salt, iterations)
    return f"pbkdf2_sha256${iterations}${salt.hex()}${digest.hex()}"


def verify_password(stored: str, password: str) -> bool:
    try:
        scheme, iterations, salt, digest = stored.split("$")
        if scheme != "pbkdf2_sha256":
            return False
        trial = hashlib.pbkdf2_hmac("sha256", password.encode(), bytes.fromhex(salt),
                                    int(iterations))
    except (ValueError, TypeError):
        return False
    return hmac.compare_digest(trial.hex(), digest)


def load_users(path) -> dict[str, str]:
    """Return {user name: password hash} from a robot_phm.opcua_users YAML file."""
    doc = load_yaml(path, USERS_FORMAT)
    users = doc.data.get("users") or {}
    if not isinstance(users, dict):
        raise ConfigError(f"{path}: users: expected a mapping of name to password hash")
    for name, stored in users.items():
        if not isinstance(stored, str) or not stored.startswith("pbkdf2_sha256$"):
            raise ConfigError(f"{path}: users.{name}: expected a pbkdf2_sha256$... hash "
                              f"(write it with `robot-phm opcua-user`), never a plain password")
    return {str(k): v for k, v in users.items()}


def add_user(path, name: str, password: str) -> None:
    """Add or replace a user in a users file (created if missing), mode 0600."""
    import yaml

    path = Path(path)
    users = load_users(path) if path.exists() else {}
    users[name] = hash_password(password)
    text = yaml.safe_dump({"format": USERS_FORMAT, "version": 1, "users": users},
                          sort_keys=True)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as handle:
        handle.write(text)


@dataclass(frozen=True)
class OpcUaSettings:
    endpoint: str = "opc.tcp://127.0.0.1:4840/robot_phm/"
    certificate: str = "out/opcua/server_cert.der"
    private_key: str = "out/opcua/server_key.pem"
    users_file: str = ""                  # empty: no user can log in (only anonymous, if on)
    allow_anonymous: bool = False
    pki_dir: str = ""                     # the trust list; empty: `pki` beside the certificate
    ca_without_crl: bool = False          # accept a trusted CA's certificates without its CRL

    @property
    def pki(self) -> Path:
        return Path(self.pki_dir) if self.pki_dir else Path(self.certificate).parent / "pki"


class UsersFile:
    """The users file as it is now: read again when it changes, so a user added with
    `robot-phm opcua-user` can log in without a restart.

    A missing file (none written yet) means no users; `problem` then says which command adds
    one. A file that cannot be read at start is an error (ConfigError); one that breaks later
    (half written, edited by hand) keeps the users read last, and `problem` says why.
    """

    def __init__(self, path: str):
        self.path = Path(path) if path else None
        self.users: dict[str, str] = {}
        self.problem = ""
        self._stamp = None
        self._lock = threading.Lock()
        self.current(strict=True)

    def current(self, *, strict: bool = False) -> dict[str, str]:
        """Return {user name: password hash} as the file holds them now."""
        if self.path is None:
            return self.users
        with self._lock:
            try:
                info = self.path.stat()
                stamp = (info.st_mtime_ns, info.st_size, info.st_ino)
            except FileNotFoundError:
                self.users, self._stamp = {}, None
                self.problem = (f"no OPC UA users: {self.path} does not exist yet; add one with "
                                f"`robot-phm opcua-user {self.path} NAME`")
                return self.users
            if stamp != self._stamp:
                try:
                    self.users = load_users(self.path)
                    self.problem = ""
                    if not self.users:
                        self.problem = (f"no OPC UA users in {self.path}; add one with "
                                        f"`robot-phm opcua-user {self.path} NAME`")
                except ConfigError as exc:
                    if strict:
                        raise
                    self.problem = f"{exc}; the users read before still apply"
                self._stamp = stamp
            return self.users


# Which certificate this connection's secure channel was opened with, and what its CreateSession
# stated. asyncua serves each connection in an asyncio task of its own, and a task runs in its
# own copy of the context: set while the channel opens, these are that connection's only.
_CHANNEL_CERTIFICATE: contextvars.ContextVar = contextvars.ContextVar("opcua_channel_cert",
                                                                      default=None)
_SESSION_CLIENT: contextvars.ContextVar = contextvars.ContextVar("opcua_session_client",
                                                                 default=None)


def _channel_bound(create):
    """Wrap a security policy factory's create(peer_certificate), which asyncua calls when a
    client opens (or renews) its secure channel, so the session checks know that certificate."""
    def bound(peer_certificate):
        _CHANNEL_CERTIFICATE.set(peer_certificate or None)
        return create(peer_certificate)
    return bound


def _user_manager(users: UsersFile, allow_anonymous: bool, judge_activation):
    from asyncua.crypto.permission_rules import User, UserRole

    class Users:
        def get_user(self, iserver, username=None, password=None, certificate=None):
            # asyncua opens a channel with security policy None for discovery and then also
            # lets a session be created and activated on it (the password in clear). Such a
            # channel has no client certificate: no session on it, whoever asks.
            if not certificate:                  # None, or b"" on a None channel
                return None
            judge_activation(certificate)        # raises ServiceError when refused
            if username is None and password is None:
                return User(role=UserRole.User) if allow_anonymous else None
            stored = users.current().get(username or "")
            if stored is None or not verify_password(stored, password or ""):
                return None
            return User(role=UserRole.User, name=username)

    return Users()


class HealthServer:
    """The asyncua server and the address space it grows as robots appear."""

    def __init__(self, settings: OpcUaSettings):
        self.settings = settings
        self.users = UsersFile(settings.users_file)
        self.trust = TrustList(settings.pki, ca_without_crl=settings.ca_without_crl)
        self.certificate_expires = ""
        self.channel_refusals = 0
        self.server = None
        self.index = None
        self.nodes: dict[str, dict] = {}        # robot id -> {path: node}
        self.values: dict[str, dict] = {}       # robot id -> {path: last written value}

    async def start(self) -> None:
        from asyncua import Server, ua
        from asyncua.crypto.cert_gen import setup_self_signed_certificate
        from cryptography.x509.oid import ExtendedKeyUsageOID

        class ChannelBoundServer(Server):
            """asyncua's server whose secure channels tell the session checks which
            certificate they were opened with (the one asyncua-internal step this relies on;
            the attack tests fail if a new asyncua changes it)."""

            async def _setup_server_nodes(self):
                await super()._setup_server_nodes()
                for factory in self._policies:
                    factory.create = _channel_bound(factory.create)

        s = self.settings
        server = ChannelBoundServer(user_manager=_user_manager(self.users, s.allow_anonymous,
                                                               self._judge_activation))
        await server.init()
        self._judge_sessions(server.iserver)
        server.set_endpoint(s.endpoint)
        server.set_server_name("robot_phm health")
        await server.set_application_uri(APPLICATION_URI)
        server.set_security_policy([ua.SecurityPolicyType.Basic256Sha256_SignAndEncrypt])
        tokens = [ua.UserNameIdentityToken] + ([ua.AnonymousIdentityToken]
                                               if s.allow_anonymous else [])
        server.set_identity_tokens(tokens)
        cert, key = Path(s.certificate), Path(s.private_key)
        cert.parent.mkdir(parents=True, exist_ok=True)
        key.parent.mkdir(parents=True, exist_ok=True)
        if cert.exists() and needs_renewal(cert):      # within RENEW_DAYS of its end: a new one
            remove_for_renewal(cert)
        await setup_self_signed_certificate(
            key, cert, APPLICATION_URI, socket.gethostname(), [ExtendedKeyUsageOID.SERVER_AUTH],
            {"countryName": "XX", "organizationName": "robot_phm",
             "commonName": "robot_phm health"})
        os.chmod(key, 0o600)
        await server.load_certificate(str(cert))
        await server.load_private_key(str(key))
        self.certificate_expires = f"{load_certificate(cert).not_valid_after_utc:%Y-%m-%d}"
        self.index = await server.register_namespace(NAMESPACE)
        self.root = await server.nodes.objects.add_folder(self.index, "RobotPHM")
        await server.start()
        self.server = server

    def _judge_sessions(self, iserver) -> None:
        """Judge every client session's CreateSession before asyncua handles it."""
        create = iserver.create_session

        def create_session(name, *args, **kwargs):
            session = create(name, *args, **kwargs)
            original = session.create_session

            async def checked(params, *a, **kw):
                uri = params.ClientDescription.ApplicationUri if params.ClientDescription else ""
                self._judge("CreateSession", params.ClientCertificate, uri or "")
                _SESSION_CLIENT.set((bytes(params.ClientCertificate), uri or ""))
                return await original(params, *a, **kw)
            session.create_session = checked
            return session
        iserver.create_session = create_session

    def _judge_activation(self, channel_certificate: bytes) -> None:
        """ActivateSession: the channel's certificate judged again, and it must still be the
        one CreateSession named on this connection (a session moved to a new connection is
        judged by that channel's certificate and the URIs it holds)."""
        created = _SESSION_CLIENT.get()
        if created is None:
            self._judge("ActivateSession", channel_certificate, None)
        else:
            self._judge("ActivateSession", created[0], created[1])

    def _judge(self, step: str, named: bytes | None, application_uri: str | None) -> None:
        """Refuse (ServiceError, counted, logged, kept in trust.refused) unless the certificate
        a session names is its channel's and the trust list accepts it for that URI."""
        from asyncua import ua
        from asyncua.common.utils import ServiceError
        from cryptography.x509 import load_der_x509_certificate

        channel = _CHANNEL_CERTIFICATE.get()
        try:
            if channel is None:
                raise Refusal("BadSecurityChecksFailed", f"{step} on a channel opened without "
                                                         "a client certificate")
            who = f"the application of channel certificate [{_sha1(channel)}]"
            if not named:
                raise Refusal("BadSecurityChecksFailed",
                              f"{step} carries no client certificate ({who})")
            if bytes(named) != bytes(channel):
                raise Refusal("BadSecurityChecksFailed",
                              f"{step} names certificate [{_sha1(named)}], not the one its "
                              f"secure channel was opened with ({who})")
            try:
                cert = load_der_x509_certificate(bytes(channel))
            except ValueError as exc:
                raise Refusal("BadCertificateInvalid", f"{who}: unreadable ({exc})") from None
            self.trust.check(cert, application_uri)
        except Refusal as refusal:
            self.channel_refusals += refusal.code == "BadSecurityChecksFailed"
            self.trust.note_refusal(refusal)
            _log.warning("OPC UA client refused at %s: %s", step, refusal)
            raise ServiceError(getattr(ua.StatusCodes, refusal.code)) from None

    def trust_problem(self) -> str:
        """Say which refused clients wait for an operator's review ("" when none)."""
        waiting = [e for e in self.trust.entries() if e["folder"] == "rejected"]
        removed = self.trust.rejected_removed
        if not waiting and not removed:
            return ""
        return (f"{len(waiting)} refused client certificate(s) wait in "
                f"{self.trust.folder / 'rejected/certs'} for review (`robot-phm opcua-trust "
                f"{self.trust.folder} --list`)"
                + (f"; {removed} older one(s) removed to keep it within "
                   f"{self.trust.max_rejected} certificates / {self.trust.max_rejected_bytes} "
                   "bytes (many refused applications: someone may be probing)" if removed
                   else ""))

    def access_problem(self) -> str:
        """Say why no client can log in now ("" when one can)."""
        if self.settings.allow_anonymous or self.users.current():
            return ""
        if self.users.path is None:
            return ("no client can log in: no users_file given; write one with `robot-phm "
                    "opcua-user FILE NAME` and set users_file")
        return f"no client can log in: {self.users.problem}"

    async def stop(self) -> None:
        if self.server is not None:
            await self.server.stop()
            self.server = None

    async def _variable(self, parent, name: str, value, unit: str = ""):
        from asyncua import ua

        node = await parent.add_variable(self.index, name, _variant_of(value))
        if unit in _UNITS:
            code, short, long = _UNITS[unit]
            await node.add_property(self.index, "EngineeringUnits", ua.EUInformation(
                NamespaceUri=_UNITS_URI, UnitId=code, DisplayName=ua.LocalizedText(short),
                Description=ua.LocalizedText(long)))
        return node

    async def _build(self, robot_id: str) -> dict:
        """Create the robot's objects and variables (the paths of `flatten`, with their initial
        values and types); return {path: node}."""
        robot = await self.root.add_object(self.index, robot_id)
        nodes, objects = {}, {}
        for path, value in flatten(RobotHealth(robot_id)).items():
            group, name = path.split(".")
            if group not in objects:
                parent = robot
                if group.startswith("Joint"):                 # Joints / Joint1..6
                    if "Joints" not in objects:
                        objects["Joints"] = await robot.add_object(self.index, "Joints")
                    parent = objects["Joints"]
                objects[group] = await parent.add_object(self.index, group)
            nodes[path] = await self._variable(objects[group], name, value,
                                               _UNIT_OF.get(path, ""))
        return nodes

    async def publish(self, robots: dict[str, RobotHealth]) -> None:
        """Write every robot's figures; only changed values are written (and notified)."""
        for robot_id, health in robots.items():
            if robot_id not in self.nodes:
                self.nodes[robot_id] = await self._build(robot_id)
                self.values[robot_id] = {}
            nodes, last = self.nodes[robot_id], self.values[robot_id]
            for path, value in flatten(health).items():
                if path in nodes and not _same(last.get(path), value):
                    await nodes[path].write_value(_variant_of(value))
                    last[path] = value


def _sha1(der: bytes) -> str:
    return hashlib.sha1(bytes(der)).hexdigest()


def _variant_of(value):
    from asyncua import ua

    if isinstance(value, bool):
        return ua.Variant(value, ua.VariantType.Boolean)
    if isinstance(value, int):
        return ua.Variant(value, ua.VariantType.Int32)
    if isinstance(value, float):
        return ua.Variant(value, ua.VariantType.Double)
    return ua.Variant(str(value), ua.VariantType.String)


def _camel(name: str) -> str:
    return "".join(part.capitalize() for part in name.split("_"))


# The unit of each number in the address space, from the health view's tables.
_UNIT_OF = {**{f"{group}.{_camel(key)}": unit
               for group, table in (("Accuracy", ACCURACY), ("Change", CHANGE),
                                    ("RemainingLife", LIFE), ("Inputs", INPUTS),
                                    ("ActiveModel", ACTIVE), ("Check", CHECK),
                                    ("Conditions", CONDITIONS))
               for key, _, unit in table},
            **{f"Joint{j}.{_camel(key)}": unit for j in JOINTS for key, _, unit in JOINT}}


def _same(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b and type(a) is type(b)


def flatten(health: RobotHealth) -> dict:
    """Return {'Group.Variable': value} of a robot's figures, the address space's paths."""
    out = {"Health.Level": health.level, "Health.LevelName": LEVELS.get(health.level, "STALE"),
           "Health.Message": health.message}
    for group, figures in (("Accuracy", health.accuracy), ("Change", health.change),
                           ("RemainingLife", health.life), ("Inputs", health.inputs),
                           ("ActiveModel", health.active_model), ("Check", health.check),
                           ("Conditions", health.conditions)):
        for key, value in figures.items():
            out[f"{group}.{_camel(key)}"] = value
    for j, row in health.joints.items():
        for key, value in row.items():
            out[f"Joint{j}.{_camel(key)}"] = value
    return out


class OpcUaThread:
    """Run a HealthServer on its own asyncio loop in a daemon thread."""

    def __init__(self, settings: OpcUaSettings):
        self.server = HealthServer(settings)
        self.loop = asyncio.new_event_loop()
        self.thread = threading.Thread(target=self.loop.run_forever, name="opcua", daemon=True)
        self.thread.start()
        self._call(self.server.start(), 60.0)

    def _call(self, coroutine, timeout: float):
        return asyncio.run_coroutine_threadsafe(coroutine, self.loop).result(timeout)

    def publish(self, robots: dict[str, RobotHealth], timeout: float = 10.0) -> None:
        self._call(self.server.publish(robots), timeout)

    def access_problem(self) -> str:
        """Say why no client can log in now, or why the users file is not what it was, or
        which refused clients wait for review."""
        return "; ".join(p for p in (self.server.access_problem() or self.server.users.problem,
                                     self.server.trust_problem()) if p)

    def stop(self) -> None:
        try:
            self._call(self.server.stop(), 10.0)
        finally:
            self.loop.call_soon_threadsafe(self.loop.stop)
            self.thread.join(timeout=10.0)
