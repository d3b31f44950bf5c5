"""Plant-dashboard nodes: the estimator's health figures on OPC UA, Prometheus and Foxglove.

Each node listens to /diagnostics (and the Foxglove bridge also to /phm/joint_health and
/phm/assessment), gathers the estimator's statuses per robot (hardware_id = robot id) in a
HealthBoard and serves them; the servers themselves live in robot_phm.servers, ROS-free. Each
node publishes a status of its own: where it listens, how many robots it serves, and the
messages it could not use.
"""

from __future__ import annotations

import json
import time
from collections import Counter
from pathlib import Path

from diagnostic_msgs.msg import DiagnosticArray
from std_msgs.msg import Float64MultiArray, String

from ..io import topics
from ..io.messages import diagnostic_status, level_of
from ..servers.health_view import HealthBoard
from ..storage.backends import is_loopback
from ..io.topics import local
from .common import DiagnosticsPublisher, GraphNode, declare, node_label, run


class _DashboardNode(GraphNode):
    """Subscribe /diagnostics into a HealthBoard; publish this node's own status."""

    def __init__(self, name: str, **kwargs):
        super().__init__(name, **kwargs)
        self.hardware_id = declare(self, "hardware_id", "plant-dashboards",
                                   "diagnostics hardware_id")
        self.board = HealthBoard(declare(self, "estimator_name", "health_estimator",
                                         "node name of the estimators whose statuses to serve"))
        self.period = declare(self, "publish_period_s", 1.0, "how often the figures are served")
        self.bad = Counter()
        self.served = 0
        self.last_error = ""
        self.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, self._on_diagnostics, 50)
        self.create_timer(self.period, self._serve_guarded)
        self.diagnostics = DiagnosticsPublisher(self, self._statuses)

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            if status.name.startswith(node_label(self) + ":"):
                continue                                   # our own status
            try:
                self.board.update(status.name, level_of(status), status.message,
                                  status.hardware_id, {kv.key: kv.value for kv in status.values})
            except (ValueError, TypeError, KeyError, IndexError) as exc:
                self.bad[f"diagnostics: {type(exc).__name__}"] += 1

    def _serve_guarded(self) -> None:
        try:
            self.serve(self.board.snapshot())
            self.served += 1
        except Exception as exc:        # a dashboard server problem must not end the node
            self.last_error = f"{type(exc).__name__}: {exc}"
            self.bad["serving failed"] += 1
            self.get_logger().warning(f"serving the figures failed: {self.last_error}")

    def serve(self, robots) -> None:
        raise NotImplementedError

    def endpoint(self) -> str:
        raise NotImplementedError

    def problem(self) -> str:
        """Say what keeps the server from serving its users ("" when nothing does)."""
        return ""

    def extra_values(self) -> dict:
        """Return more diagnostics values of this server."""
        return {}

    def _statuses(self):
        robots = sorted(self.board.snapshot())
        values = {"endpoint": self.endpoint(), "robots": ", ".join(robots),
                  "updates_served": self.served, **self.extra_values(),
                  **{f"bad input {k}": v for k, v in sorted(self.bad.items())}}
        problem = self.problem()
        level = "WARN" if self.bad or problem else "OK"
        message = f"serving {len(robots)} robot(s) at {self.endpoint()}"
        if problem:
            message += f"; {problem}"
            values["problem"] = problem
        if self.bad:
            message += f"; {sum(self.bad.values())} problems" + (
                f", last: {self.last_error}" if self.last_error else "")
        yield diagnostic_status(f"{node_label(self)}: server", level, message, self.hardware_id,
                                values)


class OpcUaServerNode(_DashboardNode):
    """OPC UA server (asyncua) of the health figures, Sign & Encrypt, users from a file."""

    def __init__(self, **kwargs):
        super().__init__("opcua_server", **kwargs)
        from ..servers.opcua import OpcUaSettings, OpcUaThread

        self.settings = OpcUaSettings(
            endpoint=declare(self, "endpoint", "opc.tcp://127.0.0.1:4840/robot_phm/",
                             "opc.tcp URL to listen on (loopback by default)"),
            certificate=declare(self, "certificate", "out/opcua/server_cert.der",
                                "server certificate (DER), created on first start"),
            private_key=declare(self, "private_key", "out/opcua/server_key.pem",
                                "server private key (PEM), created on first start"),
            users_file=declare(self, "users_file", "", "robot_phm.opcua_users YAML: user "
                               "names and PBKDF2 hashes (robot-phm opcua-user)"),
            allow_anonymous=declare(self, "allow_anonymous", False,
                                    "also accept anonymous sessions (still encrypted)"),
            pki_dir=declare(self, "pki_dir", "", "the trust list of client applications (a PKI "
                            "folder: trusted/, rejected/, revoked/); empty: pki beside the "
                            "certificate"),
            ca_without_crl=declare(self, "ca_without_crl", False, "accept what a trusted CA "
                                   "issued when its CRL is not in trusted/crl (off: refused)"))
        self.server = OpcUaThread(self.settings)
        self.get_logger().info(f"ready: OPC UA at {self.settings.endpoint} (Basic256Sha256 "
                               f"Sign & Encrypt, anonymous "
                               f"{'on' if self.settings.allow_anonymous else 'off'})")
        problem = self.problem()
        if problem:
            self.get_logger().warning(problem)
        self.get_logger().info(f"client applications are trusted in {self.settings.pki}: add "
                               f"one with `robot-phm opcua-trust {self.settings.pki} CERT`; the "
                               f"server certificate expires on "
                               f"{self.server.server.certificate_expires} (renewed at a start "
                               "within 30 days of that)")

    def extra_values(self) -> dict:
        trust = self.server.server.trust
        return {"pki": str(trust.folder), "clients_refused": trust.refusals,
                "sessions_not_of_their_channel": self.server.server.channel_refusals,
                "last_refusal": trust.refused[-1] if trust.refused else "",
                "certificate_expires": self.server.server.certificate_expires}

    def serve(self, robots) -> None:
        self.server.publish(robots)

    def endpoint(self) -> str:
        return self.settings.endpoint

    def problem(self) -> str:
        return self.server.access_problem()

    def destroy_node(self):
        self.server.stop()
        return super().destroy_node()


class MetricsExporterNode(_DashboardNode):
    """Prometheus exporter of the health figures (HTTP, text format)."""

    def __init__(self, **kwargs):
        super().__init__("metrics_exporter", **kwargs)
        from ..servers.prometheus import HealthMetrics, serve

        self.address = declare(self, "address", "127.0.0.1", "address the HTTP endpoint binds")
        port = declare(self, "port", 9464, "HTTP port (0: any free one)")
        # Named one by one: the launcher's parameter check reads these calls.
        tls = {"certfile": declare(self, "certfile", "", "TLS server certificate (PEM): HTTPS "
                                   "only"),
               "keyfile": declare(self, "keyfile", "", "TLS server key (PEM)"),
               "client_cafile": declare(self, "client_cafile", "", "CA (PEM) whose client "
                                        "certificates a scraper must present")}
        self.scheme = "https" if tls["certfile"] else "http"
        self.metrics = HealthMetrics()
        limits = {"request_deadline_s": declare(
                      self, "request_deadline_s", 10.0, "a connection (TLS handshake, request, "
                      "response) is dropped this long after it was accepted"),
                  "max_connections": declare(self, "max_connections", 16, "connections served "
                                             "at once; a new one beyond drops the oldest")}
        self.http, self.thread = serve(self.metrics, port, self.address, **tls, **limits)
        self.port = self.http.server_port
        self.get_logger().info(f"ready: Prometheus metrics at {self.endpoint()}"
                               + (", client certificates required" if tls["client_cafile"]
                                  else ""))
        if self.scheme == "http" and not is_loopback(self.address):
            self.get_logger().warning(f"metrics served in plain HTTP on {self.address}: anyone "
                                      "on that network reads them; set certfile and keyfile "
                                      "(and client_cafile) for TLS")

    def serve(self, robots) -> None:
        self.metrics.update(robots)

    def extra_values(self) -> dict:
        return {f"clients_dropped_{why.replace(' ', '_')}": n
                for why, n in self.http.dropped.items()}

    def endpoint(self) -> str:
        return f"{self.scheme}://{self.address}:{self.port}/metrics"

    def destroy_node(self):
        self.http.shutdown()
        return super().destroy_node()


class FoxgloveBridgeNode(_DashboardNode):
    """The health topics live over foxglove-sdk's WebSocket server."""

    def __init__(self, **kwargs):
        super().__init__("foxglove_bridge", **kwargs)
        from ..servers.foxglove_live import FoxgloveLive

        self.host = declare(self, "address", "127.0.0.1", "address the WebSocket server binds")
        allow_remote = declare(self, "allow_remote", False, "bind an address other than "
                               "loopback: the WebSocket has no authentication")
        cert = declare(self, "tls_cert", "", "TLS certificate (PEM): wss:// only")
        key = declare(self, "tls_key", "", "TLS private key (PEM, PKCS#8)")
        if not is_loopback(self.host) and not allow_remote:
            raise ValueError(f"address {self.host}: the Foxglove WebSocket has no "
                             "authentication; binding other than loopback needs allow_remote: "
                             "true (and tls_cert, tls_key for wss://)")
        if bool(cert) != bool(key):
            raise ValueError("tls_cert and tls_key go together")
        self.scheme = "wss" if cert else "ws"
        self.live = FoxgloveLive(self.host, declare(self, "port", 8765,
                                                    "WebSocket port (0: any free one)"),
                                 tls_cert=Path(cert).read_bytes() if cert else None,
                                 tls_key=Path(key).read_bytes() if key else None)
        if not is_loopback(self.host):
            self.get_logger().warning(
                f"Foxglove WebSocket on {self.host}: no authentication, whoever reaches "
                f"{self.endpoint()} reads the health topics"
                + ("" if cert else ", and in clear text (set tls_cert and tls_key for wss://)"))
        self.create_subscription(Float64MultiArray, local(topics.JOINT_HEALTH),
                                 self._relay_figures, 10)
        self.create_subscription(String, local(topics.ASSESSMENT), self._relay_assessment, 10)
        self.get_logger().info(f"ready: Foxglove WebSocket at {self.endpoint()}")

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        super()._on_diagnostics(msg)                       # the board, for this node's status
        self.live.log(topics.DIAGNOSTICS, {
            "header": {"stamp": {"sec": msg.header.stamp.sec,
                                 "nanosec": msg.header.stamp.nanosec}},
            "status": [{"level": level_of(s),
                        "name": s.name, "message": s.message, "hardware_id": s.hardware_id,
                        "values": [{"key": kv.key, "value": kv.value} for kv in s.values]}
                       for s in msg.status]}, time.time_ns())

    def _relay_figures(self, msg: Float64MultiArray) -> None:
        labels = msg.layout.dim[0].label.split(";") if msg.layout.dim else []
        self.live.log(topics.JOINT_HEALTH, {"labels": labels, "data": list(msg.data)},
                      time.time_ns())

    def _relay_assessment(self, msg: String) -> None:
        try:
            record = json.loads(msg.data)
        except ValueError as exc:
            self.bad[f"assessment: not JSON ({exc.__class__.__name__})"] += 1
            return
        self.live.log(topics.ASSESSMENT, record, time.time_ns())

    def serve(self, robots) -> None:
        pass                                  # relayed as messages arrive

    def endpoint(self) -> str:
        return f"{self.scheme}://{self.host}:{self.live.port}"

    def destroy_node(self):
        self.live.stop()
        return super().destroy_node()


def opcua_main(args=None) -> None:
    run(OpcUaServerNode, args)


def metrics_main(args=None) -> None:
    run(MetricsExporterNode, args)


def foxglove_main(args=None) -> None:
    run(FoxgloveBridgeNode, args)
