"""Plant dashboards: the health figures on OPC UA, Prometheus and Foxglove, with real clients."""

import asyncio
import http.client as http_client
import json
import math
import os
import socket
import threading
import time
import urllib.request
from pathlib import Path

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.parameter import Parameter
from std_msgs.msg import String

from robot_phm.io import topics
from robot_phm.io.messages import diagnostic_status, level_of
from robot_phm.monitoring.diagnostics import HealthThresholds, check_status, health_statuses
from robot_phm.servers.health_view import ACCURACY, HealthBoard
from robot_phm.servers.opcua import NAMESPACE, add_user, hash_password, load_users

BAGS = Path(__file__).resolve().parents[1] / "bags"
ROBOT = "ur3-sim"


def _record(mean_scale: float = 1.0) -> dict:
    record = json.loads((BAGS / "sample_run.assessment.json").read_text())
    record["time"] = 1_765_000_000.0
    record["accuracy"]["position_3d"]["mean"] *= mean_scale
    # the loop's conditions and thermal part, as monitoring.assess.assess_loop records them
    record["conditions"] = {
        "joint_temperature_c": [24.1, 31.5, 29.0, 26.2, 25.0, 24.8], "fastest_rate_k_per_h": 4.2,
        "fastest_joint": 2, "warming": True, "rate_limit_k_per_h": 3.0, "ambient_c": 21.0,
        "controller": {"samples": 300, "speed_scaling_mean": 1.0, "payload_kg": 0.5}}
    record["change"] = {"thermal": {"tcp_m": 42e-6}}
    record["at_reference"] = {"reference_c": 20.0, "position_3d": {"mean": 1.2e-4}}
    return record


# A check loop's record as monitoring.assess.check_loop makes it (what the dashboards show).
CHECK = {"loop_id": "ur3_check-0004-310.0", "poses": 11, "detectable_95_tcp_m": 3.8e-6,
         "detectable_95_worst_cause": "joint 1 ez T2 (varying with joint 1's angle)",
         "check": {"assessment_id": 7, "arm": {"p_value": 0.42}, "rig": {"p_value": 0.61},
                   "verdict": {"level": "OK", "cause": None,
                               "message": "no change (arm p = 0.42, rig p = 0.61)"}}}


def _statuses(record: dict, counts=None) -> list[tuple]:
    inputs = {"joint_age_s": 0.2, "camera_age_s": 0.3, "active_loop": "L7", "frames": 12,
              "windows": 3}
    return [(f"health_estimator: {name}", level, message, values) for name, level, message, values
            in health_statuses(record, None, counts or {}, inputs, HealthThresholds())] + [
        ("health_estimator: check", *check_status(CHECK))]


def _array(statuses) -> DiagnosticArray:
    msg = DiagnosticArray()
    msg.status = [diagnostic_status(name, level, message, ROBOT, values)
                  for name, level, message, values in statuses]
    return msg


def _as_board(statuses) -> HealthBoard:
    board = HealthBoard()
    for status in _array(statuses).status:
        board.update(status.name, status.level[0], status.message, status.hardware_id,
                     {kv.key: kv.value for kv in status.values})
    return board


def test_the_board_holds_what_the_estimator_publishes():
    record = _record()
    statuses = _statuses(record, {"camera pose: NaN": 2})
    board = _as_board(statuses)
    robot = board.snapshot()[ROBOT]
    accuracy = {name: values for name, _, _, values in statuses}["health_estimator: "
                                                                   "positional accuracy"]
    for key, source, _ in ACCURACY:
        assert robot.accuracy[key] == pytest.approx(float(accuracy[source]), rel=1e-5), key
    assert robot.accuracy["mean_position_error"] == pytest.approx(
        record["accuracy"]["position_3d"]["mean"], rel=1e-5)
    assert robot.accuracy["last_assessment_time"] == 1_765_000_000
    for row in record["joints"]:
        joint = robot.joints[row["joint"]]
        assert joint["mean_tcp_error"] == pytest.approx(row["mean_m"], rel=1e-5)
        assert joint["dominant_component"] == row["dominant_component"]
    assert robot.inputs["bad_inputs"] == 2 and robot.inputs["frames"] == 12
    assert robot.inputs["joint_age"] == pytest.approx(0.2)
    assert robot.check["p_value"] == pytest.approx(0.42) and robot.check["poses"] == 11
    assert robot.check["detectable_95"] == pytest.approx(3.8e-6)
    assert robot.check["loop_id"] == CHECK["loop_id"] and robot.check["level"] == 0
    assert robot.conditions["temperature_j2"] == pytest.approx(31.5)
    assert robot.conditions["temperature_rate_max"] == pytest.approx(4.2)
    assert robot.conditions["thermal_part"] == pytest.approx(42e-6)
    assert robot.conditions["mean_error_at_20c"] == pytest.approx(1.2e-4)
    assert robot.conditions["payload"] == pytest.approx(0.5) and robot.conditions["warming"]
    assert "still warming" in robot.conditions["message"]
    # The worst part decides: the trend is STALE without a history, measurement WARNs.
    assert robot.level in (1, 2, 3) and robot.message
    # Other nodes' statuses are not ours; a broken one does not break the board.
    assert board.update("stereo_camera: measurement", 0, "ok", "rig", {}) is None
    board.update("health_estimator: joint x", 0, "?", ROBOT, {"mean_tcp_error_m": "abc"})
    board.update("health_estimator: joint ", 0, "?", ROBOT, {})
    board.update("health_estimator: positional accuracy", 0, "?", ROBOT,
                 {"mean_error_m": "not a number"})
    assert math.isnan(board.snapshot()[ROBOT].accuracy["mean_position_error"])
    # Cells in namespaces: their estimators' statuses count, kept apart by robot id.
    assert board.update("cell_b/health_estimator: positional accuracy", 0, "ok", "ur3-cell-b",
                        {"mean_error_m": "1e-4"}) == "ur3-cell-b"
    assert board.update("cell_b/stereo_camera: measurement", 0, "ok", "ur3-cell-b", {}) is None
    assert board.update("cell_b/health_estimator_old: trend", 0, "ok", "ur3-cell-b", {}) is None
    snapshot = board.snapshot()
    assert snapshot["ur3-cell-b"].accuracy["mean_position_error"] == pytest.approx(1e-4)
    assert math.isnan(snapshot[ROBOT].accuracy["mean_position_error"])


def test_users_file_holds_hashes_never_passwords(tmp_path):
    path = tmp_path / "users.yaml"
    add_user(path, "plant", "s3cret-pass")
    text = path.read_text()
    assert "s3cret-pass" not in text and "pbkdf2_sha256$" in text
    assert path.stat().st_mode & 0o077 == 0
    path.write_text(text.replace(load_users(path)["plant"], "plain-text"))
    with pytest.raises(ValueError, match="users.plant: expected a pbkdf2_sha256"):
        load_users(path)


def test_opcua_user_command_stores_a_hash(tmp_path):
    import subprocess
    import sys

    users = tmp_path / "etc" / "users.yaml"
    cli = str(Path(sys.executable).parent / "robot-phm")
    result = subprocess.run([cli, "opcua-user", str(users), "hmi", "--password-stdin"],
                            input="correct horse\n", capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    from robot_phm.servers.opcua import verify_password

    stored = load_users(users)["hmi"]
    assert verify_password(stored, "correct horse") and not verify_password(stored, "wrong")
    assert "correct horse" not in users.read_text()


def test_launch_files_start_the_dashboards():
    from robot_phm.io.config_file import config_path
    from robot_phm.launch import load_launch

    for name in ("sim_cell_graph.yaml", "real_cell_graph.yaml"):
        specs, _ = load_launch(config_path(name))
        assert {"opcua_server", "metrics_exporter"} <= {s.executable for s in specs}, name
        for spec in specs:
            assert "password" not in json.dumps(spec.parameters).lower(), name


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


CLIENT_URI = "urn:robot_phm:test:client"


def _client_certificate(folder: Path, name: str, *, uri: str = CLIENT_URI, days=(-1, 365)):
    """Write a client application certificate (DER) and key (PEM) valid from days[0] to days[1]
    from now; return the security string of an asyncua client using them."""
    import datetime

    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import rsa
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    key = rsa.generate_private_key(public_exponent=65537, key_size=2048)
    now = datetime.datetime.now(datetime.timezone.utc)
    subject = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, name)])
    cert = (x509.CertificateBuilder().subject_name(subject).issuer_name(subject)
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(now + datetime.timedelta(days=days[0]))
            .not_valid_after(now + datetime.timedelta(days=days[1]))
            .add_extension(x509.SubjectAlternativeName([x509.UniformResourceIdentifier(uri),
                                                        x509.DNSName("localhost")]), False)
            .add_extension(x509.KeyUsage(True, True, True, True, False, False, False, False,
                                         False), True)
            .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.CLIENT_AUTH]), False)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), True)
            .sign(key, hashes.SHA256()))
    folder.mkdir(parents=True, exist_ok=True)
    (folder / f"{name}.der").write_bytes(cert.public_bytes(serialization.Encoding.DER))
    (folder / f"{name}.pem").write_bytes(key.private_bytes(
        serialization.Encoding.PEM, serialization.PrivateFormat.TraditionalOpenSSL,
        serialization.NoEncryption()))
    return f"Basic256Sha256,SignAndEncrypt,{folder / f'{name}.der'},{folder / f'{name}.pem'}"


def _opcua_node(ros, tmp_path, users: Path):
    """Start an OPC UA server node on a free port with this users file; return it, the
    endpoint and the client's security string (a client certificate of its own, which the
    server's trust list holds)."""
    from robot_phm.nodes.dashboards import OpcUaServerNode
    from robot_phm.servers.opcua_trust import TrustList

    endpoint = f"opc.tcp://127.0.0.1:{_free_port()}/robot_phm/"
    node = ros.add(OpcUaServerNode(context=ros.context, parameter_overrides=[
        Parameter("endpoint", value=endpoint), Parameter("users_file", value=str(users)),
        Parameter("certificate", value=str(tmp_path / "pki" / "server.der")),
        Parameter("private_key", value=str(tmp_path / "pki" / "server.pem")),
        Parameter("pki_dir", value=str(tmp_path / "trust")),
        Parameter("publish_period_s", value=0.2)]))
    security = _client_certificate(tmp_path / "clients", "test")
    TrustList(tmp_path / "trust").trust(str(tmp_path / "clients" / "test.der"))
    return node, endpoint, security


@pytest.fixture
def opcua(ros, tmp_path):
    """An OPC UA server node fed with the sample assessment's statuses; client credentials."""
    users = tmp_path / "users.yaml"
    # A cheap hash for the 100-client test; the stored iteration count is what verifies it.
    users.write_text("format: robot_phm.opcua_users\nversion: 1\nusers:\n  plant: "
                     + hash_password("s3cret-pass", iterations=2000) + "\n")
    node, endpoint, security = _opcua_node(ros, tmp_path, users)
    probe = ros.node("opcua_probe")
    pub = probe.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, 10)
    assert ros.spin_until(lambda: pub.get_subscription_count() > 0)
    statuses = _statuses(_record())
    pub.publish(_array(statuses))
    served = node.served
    assert ros.spin_until(lambda: ROBOT in node.board.snapshot() and node.served > served + 1)
    return {"node": node, "endpoint": endpoint, "security": security, "pub": pub,
            "statuses": statuses, "ros": ros}


def test_opcua_without_a_users_file_runs_refuses_logins_and_says_how_to_add_one(ros, tmp_path):
    users = tmp_path / "opcua" / "users.yaml"             # as on a fresh checkout: not there
    node, endpoint, security = _opcua_node(ros, tmp_path, users)
    heard = []
    probe = ros.node("opcua_status_probe")
    probe.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, lambda m: heard.extend(
        s for s in m.status if s.name == "opcua_server: server"), 10)
    assert ros.spin_until(lambda: heard, 15.0)
    assert level_of(heard[-1]) == 1                      # WARN
    assert f"robot-phm opcua-user {users} NAME" in heard[-1].message
    opcua = {"endpoint": endpoint, "security": security}

    async def login(user, password):
        async with await _session(opcua, user, password) as client:
            return await (await client.nodes.objects.get_child(
                [f"{await client.get_namespace_index(NAMESPACE)}:RobotPHM"])).read_browse_name()

    with pytest.raises(Exception, match="BadUserAccessDenied"):
        asyncio.run(login("plant", "s3cret-pass"))
    # The user added while the server runs logs in, and the warning goes.
    add_user(users, "plant", "s3cret-pass")
    assert asyncio.run(login("plant", "s3cret-pass")).Name == "RobotPHM"
    count = len(heard)
    assert ros.spin_until(lambda: len(heard) > count + 1, 15.0)
    assert level_of(heard[-1]) == 0, heard[-1].message
    # A file broken while it runs keeps the users it had, and says so.
    users.write_text("format: robot_phm.opcua_users\nversion: 1\nusers: [oops]\n")
    assert asyncio.run(login("plant", "s3cret-pass")).Name == "RobotPHM"
    count = len(heard)
    assert ros.spin_until(lambda: len(heard) > count + 1, 15.0)
    assert level_of(heard[-1]) == 1 and "users read before still apply" in heard[-1].message


async def _session(opcua, user="plant", password="s3cret-pass", secure=True):
    from asyncua import Client

    client = Client(opcua["endpoint"], timeout=10)
    client.application_uri = CLIENT_URI
    if user is not None:
        client.set_user(user)
        client.set_password(password)
    if secure:
        await client.set_security_string(opcua["security"])
    return client


async def _node(client, *path):
    ns = await client.get_namespace_index(NAMESPACE)
    return await client.nodes.objects.get_child([f"{ns}:{p}" for p in ("RobotPHM", ROBOT, *path)])


def test_opcua_serves_the_published_figures_with_units(opcua):
    accuracy = {n: v for n, _, _, v in opcua["statuses"]}["health_estimator: positional accuracy"]

    async def read():
        async with await _session(opcua) as client:
            out = {}
            for key, source, unit in ACCURACY:
                name = "".join(p.capitalize() for p in key.split("_"))
                node = await _node(client, "Accuracy", name)
                out[key] = (await node.read_value(), float(accuracy[source]), unit)
                if unit:
                    ns = await client.get_namespace_index(NAMESPACE)
                    eu = await (await node.get_child(f"{ns}:EngineeringUnits")).read_value()
                    assert eu.DisplayName.Text == unit, key
            out["joint2"] = await (await _node(client, "Joints", "Joint2",
                                               "DominantComponent")).read_value()
            out["level"] = await (await _node(client, "Health", "Level")).read_value()
            out["check"] = await (await _node(client, "Check", "PValue")).read_value()
            node = await _node(client, "Conditions", "TemperatureJ2")
            ns = await client.get_namespace_index(NAMESPACE)
            eu = await (await node.get_child(f"{ns}:EngineeringUnits")).read_value()
            out["temperature"] = (await node.read_value(), eu.DisplayName.Text)
            # Read-only: a client cannot write the figures.
            from asyncua import ua

            with pytest.raises(ua.UaStatusCodeError):
                node = await _node(client, "Accuracy", "MeanPositionError")
                await node.write_value(ua.Variant(0.0, ua.VariantType.Double))
            return out

    out = asyncio.run(read())
    for key, _, _ in ACCURACY:
        served, published, _ = out[key]
        assert served == pytest.approx(published, rel=1e-5), key
    assert out["joint2"] == _record()["joints"][1]["dominant_component"]
    assert out["level"] in (1, 2, 3)
    assert out["check"] == pytest.approx(0.42)
    assert out["temperature"][0] == pytest.approx(31.5) and out["temperature"][1] == "\u00b0C"


def test_opcua_subscription_sees_the_next_assessment(opcua):
    changes, ready, done = [], threading.Event(), threading.Event()

    async def watch():
        async with await _session(opcua) as client:
            class Handler:
                def datachange_notification(self, node, value, data):
                    changes.append(value)

            node = await _node(client, "Accuracy", "MeanPositionError")
            subscription = await client.create_subscription(100, Handler())
            await subscription.subscribe_data_change(node)
            ready.set()
            for _ in range(300):
                if len(changes) >= 2:
                    break
                await asyncio.sleep(0.05)
            done.set()

    thread = threading.Thread(target=lambda: asyncio.run(watch()), daemon=True)
    thread.start()
    assert ready.wait(30)
    later = _record(mean_scale=1.5)
    opcua["pub"].publish(_array(_statuses(later)))
    assert opcua["ros"].spin_until(done.is_set, 20.0)
    thread.join(10)
    assert changes[-1] == pytest.approx(later["accuracy"]["position_3d"]["mean"], rel=1e-5)


@pytest.mark.parametrize("user, password, secure, refusal", [
    ("mallory", "s3cret-pass", True, "BadUserAccessDenied"),
    ("plant", "wrong", True, "BadUserAccessDenied"),
    (None, None, True, "BadIdentityTokenRejected"),            # anonymous is off
    ("plant", "s3cret-pass", False, "BadSecurityChecksFailed"),  # unsigned, unencrypted
])
def test_opcua_refuses_unknown_users_wrong_passwords_and_plain_connections(
        opcua, user, password, secure, refusal):
    async def attempt():
        async with await _session(opcua, user, password, secure) as client:
            await _node(client, "Health", "Level")

    with pytest.raises(Exception, match=refusal):
        asyncio.run(attempt())


def test_opcua_trusts_only_the_client_applications_in_its_trust_list(opcua, tmp_path, capsys):
    """A client whose certificate signs correctly but is not trusted is refused with the right
    password and its certificate kept for review; trusted with `opcua-trust`, it is accepted;
    revoked, refused again. Expired, not yet valid and wrong-URI certificates are refused even
    when trusted, each with its reason."""
    from robot_phm.cli import main

    pki = tmp_path / "trust"
    node = opcua["node"]

    def attempt(security):
        async def run():
            async with await _session({**opcua, "security": security}) as client:
                return await (await _node(client, "Health", "Level")).read_value()
        return asyncio.run(run())

    level = attempt(opcua["security"])                    # the trusted client reads
    stranger = _client_certificate(tmp_path / "clients", "stranger")
    with pytest.raises(Exception, match="BadCertificateUntrusted"):
        attempt(stranger)
    rejected = list((pki / "rejected" / "certs").iterdir())
    assert len(rejected) == 1 and rejected[0].name.startswith("stranger")
    assert "not trusted" in node.server.server.trust.refused[-1]
    assert "wait in" in node.problem() and "for review" in node.problem()
    assert main(["opcua-trust", str(pki), str(rejected[0])]) == 0
    assert attempt(stranger) == level
    assert not list((pki / "rejected" / "certs").iterdir()) and node.problem() == ""
    assert main(["opcua-trust", str(pki), "--revoke", str(tmp_path / "clients" /
                                                         "stranger.der")]) == 0
    with pytest.raises(Exception, match="BadCertificateRevoked"):
        attempt(stranger)
    for name, kwargs, refusal, reason in (
            ("expired", {"days": (-400, -1)}, "BadCertificateTimeInvalid", "expired on"),
            ("early", {"days": (10, 400)}, "BadCertificateTimeInvalid", "not valid before"),
            ("elsewhere", {"uri": "urn:somebody:else"}, "BadCertificateUriInvalid",
             "the client says it is")):
        security = _client_certificate(tmp_path / "clients", name, **kwargs)
        assert main(["opcua-trust", str(pki), str(tmp_path / "clients" / f"{name}.der")]) == 0
        with pytest.raises(Exception, match=refusal):
            attempt(security)
        assert reason in node.server.server.trust.refused[-1], name
    capsys.readouterr()
    assert main(["opcua-trust", str(pki), "--list"]) == 0
    listing = capsys.readouterr().out
    assert "revoked  stranger" in listing and "trusted  test" in listing
    assert attempt(opcua["security"]) == level                      # the trusted one still


def test_the_servers_certificate_is_renewed_within_30_days_of_its_end(tmp_path):
    import datetime

    from robot_phm.servers.opcua import OpcUaSettings, OpcUaThread
    from robot_phm.servers.opcua_trust import load_certificate, needs_renewal

    _client_certificate(tmp_path, "server", uri="urn:robot_phm:health:server", days=(-300, 10))
    cert, key = tmp_path / "server.der", tmp_path / "server.pem"
    assert needs_renewal(cert)
    server = OpcUaThread(OpcUaSettings(endpoint=f"opc.tcp://127.0.0.1:{_free_port()}/x/",
                                       certificate=str(cert), private_key=str(key)))
    try:
        left = load_certificate(cert).not_valid_after_utc - datetime.datetime.now(
            datetime.timezone.utc)
        assert left.days >= 360 and not needs_renewal(cert)
        assert (tmp_path / "server.der.old").exists()           # the old one kept aside
        expires = load_certificate(cert).not_valid_after_utc
        assert server.server.certificate_expires == f"{expires:%Y-%m-%d}"
    finally:
        server.stop()


def test_opcua_attack_list_writes_oversized_messages_and_connection_floods(opcua):
    """A logged-in client cannot write a figure; a message that claims to be huge and 200
    connections opened and dropped at once leave the server serving."""
    from asyncua import ua

    async def write():
        async with await _session(opcua) as client:
            await (await _node(client, "Health", "Level")).write_value(
                ua.DataValue(ua.Variant(0, ua.VariantType.Int32)))

    with pytest.raises(Exception, match="BadUserAccessDenied|BadNotWritable"):
        asyncio.run(write())
    host, port = opcua["endpoint"].split("//")[1].split("/")[0].split(":")
    for claim in (b"HELF" + (2 ** 31 - 1).to_bytes(4, "little"),
                  b"MSGF" + (100_000_000).to_bytes(4, "little") + b"\0" * 16):
        with socket.create_connection((host, int(port)), timeout=5) as raw:
            raw.sendall(claim + os.urandom(4096))
    flood = [socket.create_connection((host, int(port)), timeout=5) for _ in range(200)]
    for raw in flood:
        raw.close()

    async def read():
        async with await _session(opcua) as client:
            return await (await _node(client, "Health", "Level")).read_value()

    assert asyncio.run(read()) in (0, 1, 2, 3)
    assert opcua["node"].bad == {}


def test_opcua_refuses_a_session_on_an_unencrypted_channel(opcua):
    """Bypass the client's own endpoint check: a channel with security None, then a session."""
    import os

    from asyncua import Client, ua

    async def attempt():
        client = Client(opcua["endpoint"], timeout=10)
        await client.connect_socket()
        try:
            await client.send_hello()
            await client.open_secure_channel()              # allowed: discovery needs it
            params = ua.CreateSessionParameters(
                ClientNonce=os.urandom(32), EndpointUrl=opcua["endpoint"], SessionName="x",
                RequestedSessionTimeout=60000, MaxResponseMessageSize=0,
                ClientDescription=ua.ApplicationDescription(
                    ApplicationUri="urn:x", ApplicationName=ua.LocalizedText("x"),
                    ApplicationType=ua.ApplicationType.Client))
            await client.uaclient.create_session(params)
            token = ua.UserNameIdentityToken(UserName="plant", Password=b"s3cret-pass",
                                             PolicyId="username")
            await client.uaclient.activate_session(ua.ActivateSessionParameters(
                UserIdentityToken=token, LocaleIds=["en"]))
        finally:
            client.disconnect_socket()

    with pytest.raises(Exception, match="BadSecurityChecksFailed"):
        asyncio.run(attempt())


def _altered_session(opcua, security, session_certificate=b"", *, activate=True):
    """Open a Sign & Encrypt channel with `security`'s certificate (the attacker's), then send
    CreateSession with `session_certificate` instead of the channel's (None: no certificate;
    bytes: another application's, e.g. the trusted client's public one) and the password;
    return the Health.Level it could read. `activate=False` reads without ActivateSession."""
    from asyncua import ua

    async def run():
        client = await _session({**opcua, "security": security})
        original = client.uaclient.create_session

        async def altered(params):
            if session_certificate != b"":
                params.ClientCertificate = session_certificate
            return await original(params)
        client.uaclient.create_session = altered
        if activate:
            async with client:
                return await (await _node(client, "Health", "Level")).read_value()
        await client.connect_socket()
        try:
            await client.send_hello()
            await client.open_secure_channel()
            await client.create_session()
            ns = await client.get_namespace_index(NAMESPACE)
            return ns, ua.StatusCodes.Good
        finally:
            client.disconnect_socket()
    return asyncio.run(run())


def test_opcua_judges_the_channels_certificate_not_the_one_a_session_names(opcua, tmp_path):
    """An application the trust list does not hold, with the password, opens a Sign & Encrypt
    channel with its own certificate: a session without a certificate, a session naming the
    trusted client's certificate (sent in the clear on every connection) and a session never
    activated are all refused, counted and logged; the trusted client still reads."""
    server = opcua["node"].server.server
    stranger = _client_certificate(tmp_path / "clients", "intruder")
    trusted = (tmp_path / "clients" / "test.der").read_bytes()
    for certificate, refusal, reason in (
            (None, "BadSecurityChecksFailed", "CreateSession carries no client certificate"),
            (trusted, "BadSecurityChecksFailed", "not the one its secure channel was opened "
                                                 "with")):
        before = server.channel_refusals
        with pytest.raises(Exception, match=refusal):
            _altered_session(opcua, stranger, certificate)
        assert server.channel_refusals == before + 1
        assert reason in server.trust.refused[-1], server.trust.refused[-1]
    with pytest.raises(Exception, match="BadCertificateUntrusted|BadSecurityChecksFailed"):
        _altered_session(opcua, stranger, activate=False)
    # The trusted client's own application with its own channel is served, as before.
    assert _altered_session(opcua, opcua["security"]) in (0, 1, 2, 3)


def test_opcua_survives_dropped_and_many_clients(opcua):
    host, port = opcua["endpoint"].split("//")[1].split("/")[0].split(":")
    # A client that goes mid-request: half a HELLO message, then the socket closes.
    for _ in range(5):
        with socket.create_connection((host, int(port)), timeout=5) as raw:
            raw.sendall(b"HELF\x38\x00\x00\x00\x00\x00")
    # A client that closes while its read is in flight.
    async def abandon():
        client = await _session(opcua)
        await client.connect()
        node = await _node(client, "Health", "Level")
        task = asyncio.ensure_future(node.read_value())
        client.uaclient.protocol.transport.abort()
        await asyncio.gather(task, return_exceptions=True)

    asyncio.run(abandon())

    async def one():
        async with await _session(opcua) as client:
            return await (await _node(client, "Health", "Level")).read_value()

    async def many(n, batch):
        levels = []
        for start in range(0, n, batch):
            levels += await asyncio.gather(*(one() for _ in range(start, min(n, start + batch))))
        return levels

    levels = asyncio.run(many(100, 20))
    assert len(levels) == 100 and len(set(levels)) == 1
    # Still serving, and it says so.
    assert asyncio.run(one()) == levels[0]
    assert opcua["node"].bad == {}


def test_prometheus_exporter_serves_the_figures(ros):
    from prometheus_client.parser import text_string_to_metric_families

    from robot_phm.nodes.dashboards import MetricsExporterNode

    node = ros.add(MetricsExporterNode(context=ros.context, parameter_overrides=[
        Parameter("port", value=0), Parameter("publish_period_s", value=0.2)]))
    probe = ros.node("metrics_probe")
    pub = probe.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, 10)
    assert ros.spin_until(lambda: pub.get_subscription_count() > 0)
    record = _record()
    pub.publish(_array(_statuses(record, {"camera pose: NaN": 3})))
    served = node.served
    assert ros.spin_until(lambda: ROBOT in node.board.snapshot() and node.served > served + 1)
    assert node.endpoint().startswith("http://127.0.0.1:")
    text = urllib.request.urlopen(node.endpoint(), timeout=10).read().decode()
    samples = {(s.name, tuple(sorted(s.labels.items()))): s.value
               for family in text_string_to_metric_families(text) for s in family.samples}

    def value(name, **labels):
        return samples[(name, tuple(sorted({"robot_id": ROBOT, **labels}.items())))]

    assert value("robot_phm_position_error_meters", stat="mean") == pytest.approx(
        record["accuracy"]["position_3d"]["mean"], rel=1e-5)
    assert value("robot_phm_joint_tcp_error_meters", joint="2", stat="mean") == pytest.approx(
        record["joints"][1]["mean_m"], rel=1e-5)
    assert value("robot_phm_last_assessment_timestamp_seconds") == 1_765_000_000
    assert value("robot_phm_bad_inputs") == 3 and value("robot_phm_frames") == 12
    assert value("robot_phm_health_level") in (1, 2, 3)
    assert value("robot_phm_check_p_value") == pytest.approx(0.42)
    assert value("robot_phm_check_level") == 0
    assert value("robot_phm_check_detectable_95_meters") == pytest.approx(3.8e-6)
    assert value("robot_phm_joint_temperature_celsius", joint="3") == pytest.approx(29.0)
    assert value("robot_phm_thermal_part_meters") == pytest.approx(42e-6)
    assert value("robot_phm_position_error_at_20c_meters") == pytest.approx(1.2e-4)
    # Bound to loopback only.
    port = node.port
    other = [a for a in socket.gethostbyname_ex(socket.gethostname())[2]
             if not a.startswith("127.")]
    for address in other[:1]:
        with pytest.raises(OSError):
            socket.create_connection((address, port), timeout=2).close()


def test_prometheus_over_tls_with_client_certificates(tmp_path):
    """TLS on the scrape endpoint: plain HTTP to it, a scraper without a client certificate and
    one whose certificate another CA signed are refused; the plant's scraper reads."""
    import ssl

    from robot_phm.servers.prometheus import HealthMetrics, serve
    from tls_helpers import TestCA

    ca, other = TestCA(tmp_path / "ca"), TestCA(tmp_path / "other", "another CA")
    cert, key = ca.issue("metrics", server=True)
    client = ca.issue("scraper", server=False)
    stranger = other.issue("stranger", server=False)
    metrics = HealthMetrics()
    http, _ = serve(metrics, 0, "127.0.0.1", certfile=str(cert), keyfile=str(key),
                    client_cafile=str(ca.cert_path))
    url = f"https://127.0.0.1:{http.server_port}/metrics"

    def scrape(chain=None):
        context = ssl.create_default_context(cafile=str(ca.cert_path))
        if chain:
            context.load_cert_chain(*map(str, chain))
        return urllib.request.urlopen(url, timeout=10, context=context).read().decode()

    try:
        assert "# TYPE robot_phm_health_level gauge" in scrape(client)
        for chain in (None, stranger):
            with pytest.raises((ssl.SSLError, OSError)):
                scrape(chain)
        with pytest.raises((http_client.RemoteDisconnected, ConnectionResetError,
                            http_client.BadStatusLine)):        # plain HTTP to the TLS port
            urllib.request.urlopen(f"http://127.0.0.1:{http.server_port}/metrics",
                                   timeout=10).read()
        flood = [socket.create_connection(("127.0.0.1", http.server_port), timeout=5)
                 for _ in range(200)]
        for raw in flood:                                        # opened and dropped
            raw.close()
        assert "# TYPE robot_phm_health_level gauge" in scrape(client)
    finally:
        http.shutdown()
    with pytest.raises(ValueError, match="needs both certfile and keyfile"):
        serve(metrics, 0, certfile=str(cert))
    with pytest.raises(ValueError, match="client_cafile .* needs TLS"):
        serve(metrics, 0, client_cafile=str(ca.cert_path))


def test_prometheus_drops_slow_clients_and_a_scrape_goes_through(tmp_path):
    """The limit's worth of clients that trickle a byte every 0.3 s hold no thread past the
    request deadline; a scrape made while they hold every slot is served (the oldest is
    dropped for it); the drops are counted. A per-read timeout let them hold their threads for
    as long as they liked."""
    from robot_phm.servers.prometheus import HealthMetrics, serve

    http, _ = serve(HealthMetrics(), 0, "127.0.0.1", request_deadline_s=1.5, max_connections=3)
    stop = threading.Event()

    def trickle(sock):
        try:
            for byte in b"GET /metrics HTTP/1.0\r\nX-Slow: " + b"a" * 1000:
                if stop.is_set():
                    return
                sock.sendall(bytes([byte]))
                time.sleep(0.3)
        except OSError:
            return                                           # dropped by the server
        finally:
            sock.close()

    slow = [socket.create_connection(("127.0.0.1", http.server_port), timeout=10)
            for _ in range(3)]
    threads = [threading.Thread(target=trickle, args=(s,), daemon=True) for s in slow]
    try:
        for t in threads:
            t.start()
        time.sleep(0.3)                                      # they hold every slot now
        text = urllib.request.urlopen(f"http://127.0.0.1:{http.server_port}/metrics",
                                      timeout=30).read().decode()
        assert "# TYPE robot_phm_health_level gauge" in text
        for t in threads:                                    # each dropped at its deadline
            t.join(30)
        assert not any(t.is_alive() for t in threads)
        assert sum(http.dropped.values()) >= 3 and http.dropped["deadline"] >= 2, http.dropped
    finally:
        stop.set()
        http.shutdown()
    with pytest.raises(ValueError, match="must be positive"):
        serve(HealthMetrics(), 0, max_connections=0)


def test_foxglove_refuses_a_remote_address_unless_asked(ros):
    from robot_phm.nodes.dashboards import FoxgloveBridgeNode

    with pytest.raises(ValueError, match="no authentication; binding other than loopback needs "
                                         "allow_remote"):
        FoxgloveBridgeNode(context=ros.context, parameter_overrides=[
            Parameter("address", value="0.0.0.0"), Parameter("port", value=0)])


def test_foxglove_bridge_serves_the_health_topics_live(ros):
    import websockets.sync.client

    from robot_phm.nodes.dashboards import FoxgloveBridgeNode

    node = ros.add(FoxgloveBridgeNode(context=ros.context, parameter_overrides=[
        Parameter("port", value=0)]))
    probe = ros.node("foxglove_probe")
    pub = probe.create_publisher(String, topics.ASSESSMENT, 10)
    assert ros.spin_until(lambda: pub.get_subscription_count() > 0)
    with websockets.sync.client.connect(node.endpoint(), open_timeout=10,
                                        subprotocols=["foxglove.sdk.v1"]) as ws:
        channels, deadline = {}, time.monotonic() + 20
        while len(channels) < 3 and time.monotonic() < deadline:
            msg = json.loads(ws.recv(timeout=10))
            if msg.get("op") == "advertise":
                channels.update({c["topic"]: c for c in msg["channels"]})
        assert {topics.DIAGNOSTICS, topics.JOINT_HEALTH, topics.ASSESSMENT} <= set(channels)
        assert channels[topics.ASSESSMENT]["encoding"] == "json"
        ws.send(json.dumps({"op": "subscribe", "subscriptions": [
            {"id": 1, "channelId": channels[topics.ASSESSMENT]["id"]}]}))
        record = _record()
        record["accuracy"]["orientation"]["max"] = float("nan")     # JSON has no nan: null
        got = []

        def receive():
            while not got:
                frame = ws.recv(timeout=20)
                if isinstance(frame, bytes) and frame[0] == 1:          # message data
                    got.append(json.loads(frame[1 + 4 + 8:]))

        reader = threading.Thread(target=receive, daemon=True)
        reader.start()
        for _ in range(50):
            pub.publish(String(data=json.dumps(record)))
            if ros.spin_until(lambda: bool(got), 0.5):
                break
        reader.join(5)
    assert got and got[0]["loop_id"] == record["loop_id"]
    assert got[0]["accuracy"]["orientation"]["max"] is None


def _ca_issued_app(ca, days=(-1, 30)):
    """A CA-issued application certificate with its URI (what a plant's CA hands out)."""
    import datetime

    from cryptography import x509
    from cryptography.hazmat.primitives import hashes

    from tls_helpers import _key

    now = datetime.datetime.now(datetime.timezone.utc)
    return (x509.CertificateBuilder()
            .subject_name(x509.Name([x509.NameAttribute(x509.NameOID.COMMON_NAME, "hmi")]))
            .issuer_name(ca.cert.subject).public_key(_key().public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now + datetime.timedelta(days=days[0]))
            .not_valid_after(now + datetime.timedelta(days=days[1]))
            .add_extension(x509.SubjectAlternativeName([x509.UniformResourceIdentifier(
                CLIENT_URI)]), False)
            .sign(ca.key, hashes.SHA256()))


def _crl(ca, revoked=(), *, key=None, hours=(0, 7 * 24)):
    """A CRL of `ca` (signed by `key`, default the CA's) listing `revoked` serials, valid from
    now + hours[0] to now + hours[1]; DER."""
    import datetime

    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization

    now = datetime.datetime.now(datetime.timezone.utc)
    builder = (x509.CertificateRevocationListBuilder().issuer_name(ca.cert.subject)
               .last_update(now + datetime.timedelta(hours=hours[0]))
               .next_update(now + datetime.timedelta(hours=hours[1])))
    for serial in revoked:
        builder = builder.add_revoked_certificate(
            x509.RevokedCertificateBuilder().serial_number(serial).revocation_date(now).build())
    return builder.sign(key or ca.key, hashes.SHA256()).public_bytes(serialization.Encoding.DER)


def test_a_trust_list_of_a_ca_trusts_what_it_issues_until_its_crl_revokes_it(tmp_path):
    """Revocation fails closed: a trusted CA's certificates are accepted only with its current
    CRL, verified against it, that does not list them; a CRL of another key, an expired or
    not yet valid one, an unreadable file, a CA without keyCertSign or out of its validity all
    refuse, each with its reason."""
    from robot_phm.servers.opcua_trust import Refusal, TrustList, load_certificate
    from tls_helpers import TestCA, _key

    ca = TestCA(tmp_path / "ca", "plant CA")
    trust = TrustList(tmp_path / "pki")
    issued = load_certificate(ca.issue("hmi", server=False)[0])
    with pytest.raises(Refusal, match="BadCertificateUriInvalid"):      # no application URI
        trust.check(issued, CLIENT_URI)
    app = _ca_issued_app(ca)
    with pytest.raises(Refusal, match="BadCertificateUntrusted"):
        trust.check(app, CLIENT_URI)
    (tmp_path / "pki" / "trusted" / "certs" / "ca.crt").write_bytes(ca.cert_path.read_bytes())
    with pytest.raises(Refusal, match="no CRL of CA plant CA"):        # a CA needs its CRL
        trust.check(app, CLIENT_URI)
    TrustList(tmp_path / "pki", ca_without_crl=True).check(app, CLIENT_URI)   # unless told
    crl = tmp_path / "pki" / "trusted" / "crl" / "ca.crl"
    crl.write_bytes(_crl(ca))
    trust.check(app, CLIENT_URI)                                       # issued by a trusted CA
    for data, reason in ((_crl(ca, key=_key()), "no CRL of CA plant CA signed by it"),
                         (_crl(ca, hours=(-48, -1)), "CRL ca.crl is not current"),
                         (_crl(ca, hours=(2, 48)), "CRL ca.crl is not current"),
                         (b"not a CRL", "ca.crl cannot be read")):
        crl.write_bytes(data)
        with pytest.raises(Refusal, match="BadCertificateRevocationUnknown") as refused:
            trust.check(app, CLIENT_URI)
        assert reason in str(refused.value)
    crl.write_bytes(_crl(ca, [app.serial_number]))
    with pytest.raises(Refusal, match="revoked by ca.crl"):
        trust.check(app, CLIENT_URI)
    # Another CA's CRL listing the same serial does not revoke it (serials are per issuer).
    other = TestCA(tmp_path / "other", "other CA")
    crl.write_bytes(_crl(ca))
    (tmp_path / "pki" / "trusted" / "crl" / "other.crl").write_bytes(
        _crl(other, [app.serial_number]))
    trust.check(app, CLIENT_URI)
    # An unreadable file in revoked/certs refuses every client until it is fixed.
    bad = tmp_path / "pki" / "revoked" / "certs" / "broken.der"
    bad.write_bytes(b"garbage")
    with pytest.raises(Refusal, match="revoked/certs/broken.der cannot be read"):
        trust.check(app, CLIENT_URI)
    bad.unlink()


def test_opcua_trust_names_a_certificate_by_its_exact_identity(tmp_path, capsys):
    """8 hex digits (an attacker grinds 32 bits) are refused; 16 or more that match one
    certificate, or a full SHA-1 or SHA-256 thumbprint, name it; `opcua-trust` shows who it is
    about to trust; a self-signed certificate whose signature does not verify is not trusted."""
    from robot_phm.cli import main
    from robot_phm.servers.opcua_trust import (TrustList, load_certificate, sha256_thumbprint,
                                               thumbprint)

    pki = tmp_path / "pki"
    trust = TrustList(pki)
    _client_certificate(tmp_path / "clients", "hmi")
    cert = load_certificate(tmp_path / "clients" / "hmi.der")
    trust._reject(cert)                                  # as a refused client's lands there
    for short in (thumbprint(cert)[:8], sha256_thumbprint(cert)[:15]):
        with pytest.raises(ValueError, match="at least 16 hex digits"):
            trust.find(short)
    with pytest.raises(ValueError, match="no certificate .* has this thumbprint"):
        trust.find("0" * 40)
    for name in (thumbprint(cert)[:16], thumbprint(cert).upper(), sha256_thumbprint(cert)):
        assert sha256_thumbprint(trust.find(name)) == sha256_thumbprint(cert)
    assert main(["opcua-trust", str(pki), sha256_thumbprint(cert)[:20]]) == 0
    shown = capsys.readouterr().out
    assert f"trusting hmi ({CLIENT_URI}), valid " in shown and sha256_thumbprint(cert) in shown
    assert [e["folder"] for e in trust.entries()] == ["trusted"]
    tampered = bytearray((tmp_path / "clients" / "hmi.der").read_bytes())
    tampered[-1] ^= 0xFF                                 # the signature's last byte
    (tmp_path / "forged.der").write_bytes(bytes(tampered))
    with pytest.raises(ValueError, match="self-signature does not verify"):
        trust.trust(str(tmp_path / "forged.der"))


def test_rejected_certificates_are_bounded_oldest_first(tmp_path):
    from robot_phm.servers.opcua_trust import Refusal, TrustList, load_certificate

    trust = TrustList(tmp_path / "pki", max_rejected=3)
    for i in range(5):
        _client_certificate(tmp_path / "clients", f"app{i}")
        with pytest.raises(Refusal, match="BadCertificateUntrusted"):
            trust.check(load_certificate(tmp_path / "clients" / f"app{i}.der"), CLIENT_URI)
    kept = sorted(e["subject"] for e in trust.entries())
    assert kept == ["app2", "app3", "app4"] and trust.rejected_removed == 2
    small = TrustList(tmp_path / "pki2", max_rejected_bytes=2000)   # about two certificates
    for i in range(4):
        with pytest.raises(Refusal):
            small.check(load_certificate(tmp_path / "clients" / f"app{i}.der"), CLIENT_URI)
    assert sum(f.stat().st_size for f in (tmp_path / "pki2/rejected/certs").iterdir()) <= 2000
    assert small.rejected_removed >= 2


def test_a_trusted_ca_vouches_only_while_valid_and_allowed_to_sign(tmp_path):
    import datetime

    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization

    from robot_phm.servers.opcua_trust import Refusal, TrustList
    from tls_helpers import TestCA

    now = datetime.datetime.now(datetime.timezone.utc)
    for name, usage, days, reason in (
            ("no keyCertSign", x509.KeyUsage(True, False, False, False, False, False, True,
                                             False, False), (-1, 30), "keyCertSign"),
            ("expired CA", x509.KeyUsage(False, False, False, False, False, True, True, False,
                                         False), (-30, -1), "not now")):
        ca = TestCA(tmp_path / name, name)
        ca.cert = (x509.CertificateBuilder().subject_name(ca.cert.subject)
                   .issuer_name(ca.cert.subject).public_key(ca.key.public_key())
                   .serial_number(x509.random_serial_number())
                   .not_valid_before(now + datetime.timedelta(days=days[0] - 1))
                   .not_valid_after(now + datetime.timedelta(days=days[1]))
                   .add_extension(x509.BasicConstraints(ca=True, path_length=None), True)
                   .add_extension(usage, True).sign(ca.key, hashes.SHA256()))
        pki = tmp_path / f"pki {name}"
        trust = TrustList(pki, ca_without_crl=True)
        (pki / "trusted" / "certs" / "ca.der").write_bytes(
            ca.cert.public_bytes(serialization.Encoding.DER))
        with pytest.raises(Refusal, match="BadCertificateIssuerUseNotAllowed") as refused:
            trust.check(_ca_issued_app(ca), CLIENT_URI)
        assert reason in str(refused.value), name
