"""The health figures as Prometheus gauges (prometheus-client), for Grafana.

Metric names follow Prometheus' conventions: base units in the name (meters, radians, seconds),
labels robot_id (and joint, stat). The HTTP endpoint binds to a configurable address, loopback
by default. A robot whose figures are not known yet exports nan, which Prometheus stores as
such (Grafana shows a gap).
"""

from __future__ import annotations

import math
import socket
import ssl
import threading
from pathlib import Path
from wsgiref.simple_server import make_server

from prometheus_client import CollectorRegistry, Gauge, make_wsgi_app
from prometheus_client.exposition import ThreadingWSGIServer, _SilentHandler

from .health_view import RobotHealth

_STATS = ("mean", "std", "max")


class HealthMetrics:
    """Gauges of every robot's figures in a registry of their own."""

    def __init__(self, registry: CollectorRegistry | None = None):
        self.registry = registry or CollectorRegistry()
        g = self._gauge
        self.level = g("health_level", "overall health: 0 OK, 1 WARN, 2 ERROR, 3 STALE")
        self.position = g("position_error_meters", "TCP position error over the working volume",
                          ["stat"])
        self.orientation = g("orientation_error_radians",
                             "TCP orientation error over the working volume", ["stat"])
        self.chi2 = g("fit_chi2_per_dof", "chi2 per degree of freedom of the last fit")
        self.assessed = g("last_assessment_timestamp_seconds",
                          "epoch time of the last assessment")
        self.joint_error = g("joint_tcp_error_meters", "TCP error a joint causes",
                             ["joint", "stat"])
        self.joint_level = g("joint_health_level", "joint health: 0 OK, 1 WARN, 2 ERROR, 3 STALE",
                             ["joint"])
        self.change_p = g("change_p_value", "p-value of the change test against the baseline")
        self.change_size = g("change_size_meters", "RMS size of the change against the baseline")
        self.change_level = g("change_level", "trend status: 0 OK, 1 WARN, 2 ERROR, 3 STALE")
        self.life = g("remaining_life_seconds", "time until the mean error reaches its limit",
                      ["bound"])
        self.input_age = g("input_age_seconds", "time since the last input", ["input"])
        self.frames = g("frames", "camera frames of the active loop kept by the estimator")
        self.dropped = g("bad_inputs", "inputs the estimator dropped (bad or unpaired), "
                                       "since it started")
        self.active_id = g("active_model_assessment_id", "the assessment whose model is "
                                                         "active (compensates); NaN: none")
        self.active_age = g("active_model_age_seconds", "time since the active model was "
                                                        "accepted or activated")
        self.active_checks = g("active_model_checks_passed", "1 when every check of the "
                                                             "active model passed")
        self.check_p = g("check_p_value", "p-value of the latest check loop against the "
                                          "active model (arm, rig fitted out)")
        self.check_level = g("check_level", "latest check loop: 0 OK, 1 WARN (a change or a "
                                            "moved rig), 3 none yet")
        self.check_detectable = g("check_detectable_95_meters", "smallest change of the "
                                  "hardest single cause the latest check finds at 95 %, mean TCP")
        self.temperature = g("joint_temperature_celsius", "the latest loop's mean joint "
                                                          "temperature, as the controller reads it",
                             ["joint"])
        self.warming = g("temperature_rate_kelvin_per_hour", "the latest loop's fastest joint "
                                                             "temperature change")
        self.thermal = g("thermal_part_meters", "mean TCP change the thermal model took out of "
                                                "the latest change test (like with like)")
        self.at_reference = g("position_error_at_20c_meters", "mean TCP position error over the "
                                                              "volume with every joint at 20 degC")

    def _gauge(self, name: str, documentation: str, labels=()):
        return Gauge(f"robot_phm_{name}", documentation, ["robot_id", *labels],
                     registry=self.registry)

    def update(self, robots: dict[str, RobotHealth]) -> None:
        for rid, h in robots.items():
            self.level.labels(rid).set(h.level)
            for stat in _STATS:
                self.position.labels(rid, stat).set(h.accuracy[f"{stat}_position_error"])
                self.orientation.labels(rid, stat).set(h.accuracy[f"{stat}_orientation_error"])
            self.chi2.labels(rid).set(h.accuracy["chi2_per_dof"])
            self.assessed.labels(rid).set(h.accuracy["last_assessment_time"])
            for joint, row in h.joints.items():
                self.joint_error.labels(rid, str(joint), "mean").set(row["mean_tcp_error"])
                self.joint_error.labels(rid, str(joint), "max").set(row["max_tcp_error"])
                self.joint_level.labels(rid, str(joint)).set(row["level"])
            self.change_p.labels(rid).set(h.change["p_value"])
            self.change_size.labels(rid).set(h.change["size_rms"])
            self.change_level.labels(rid).set(h.change["level"])
            for bound, key in (("estimate", "hours_to_threshold"),
                               ("low", "hours_to_threshold_low"),
                               ("high", "hours_to_threshold_high")):
                hours = h.life[key]
                self.life.labels(rid, bound).set(hours * 3600.0 if math.isfinite(hours) else hours)
            self.input_age.labels(rid, "joints").set(h.inputs["joint_age"])
            self.input_age.labels(rid, "camera").set(h.inputs["camera_age"])
            self.frames.labels(rid).set(h.inputs["frames"])
            self.dropped.labels(rid).set(h.inputs["bad_inputs"])
            self.active_id.labels(rid).set(h.active_model["assessment_id"])
            self.active_age.labels(rid).set(h.active_model["age"])
            self.active_checks.labels(rid).set(float(h.active_model["checks_passed"]))
            self.check_p.labels(rid).set(h.check["p_value"])
            self.check_level.labels(rid).set(h.check["level"])
            self.check_detectable.labels(rid).set(h.check["detectable_95"])
            for joint in h.joints:
                self.temperature.labels(rid, str(joint)).set(
                    h.conditions[f"temperature_j{joint}"])
            self.warming.labels(rid).set(h.conditions["temperature_rate_max"])
            self.thermal.labels(rid).set(h.conditions["thermal_part"])
            self.at_reference.labels(rid).set(h.conditions["mean_error_at_20c"])


# A connection that says nothing for this long is dropped and its thread freed.
REQUEST_DEADLINE_S = 10.0      # a whole connection: TLS handshake, request and response
MAX_CONNECTIONS = 16


class _Server(ThreadingWSGIServer):
    """prometheus-client's server with three bounds a plant network needs.

    The TLS handshake happens in the connection's own thread: prometheus-client wraps the
    listening socket, so accept() itself shakes hands and one client that connects and says
    nothing stalls the endpoint for every scraper (measured: 200 silent connections, the next
    scrape timed out). Each connection is shut down `request_deadline_s` after it was accepted,
    whatever it is doing: a per-read timeout let a client that sends a byte every few seconds
    hold its thread for as long as it liked. At most `max_connections` are served at once: a
    new one beyond that shuts the oldest down (a scrape takes milliseconds, so the oldest is a
    slow client's), so a scrape goes through at once while the limit's worth of slow clients
    hold on, and the threads stay bounded. Dropped clients are counted in `dropped`."""

    request_queue_size = 64
    tls = None                          # an ssl.SSLContext for HTTPS
    request_deadline_s = REQUEST_DEADLINE_S
    max_connections = MAX_CONNECTIONS

    def server_activate(self):
        super().server_activate()
        self.active: dict = {}          # the connections being served, oldest first
        self.dropped = {"deadline": 0, "oldest at the limit": 0}
        self._lock = threading.Lock()

    def get_request(self):
        sock, address = self.socket.accept()
        if self.tls is not None:
            sock = self.tls.wrap_socket(sock, server_side=True, do_handshake_on_connect=False)
        return sock, address

    def process_request(self, request, client_address):
        with self._lock:
            while len(self.active) >= self.max_connections:
                self._drop(self.active.pop(next(iter(self.active))), "oldest at the limit")
            self.active[id(request)] = request
        super().process_request(request, client_address)

    def process_request_thread(self, request, client_address):
        # The deadline: the socket is shut down under the handler, which then ends.
        timer = threading.Timer(self.request_deadline_s, self._expire, (request,))
        timer.daemon = True
        timer.start()
        try:
            super().process_request_thread(request, client_address)
        finally:
            timer.cancel()
            with self._lock:
                self.active.pop(id(request), None)

    def _expire(self, request) -> None:
        with self._lock:
            if self.active.pop(id(request), None) is None:
                return                    # ended (or was dropped) meanwhile
            self._drop(request, "deadline")

    def _drop(self, request, why: str) -> None:
        """Shut a connection down under its handler (the lock held); count why."""
        self.dropped[why] += 1
        try:
            request.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass                          # already closed by its handler

    def handle_error(self, request, client_address):
        pass                # a refused handshake or a dropped scraper: nothing to report


class _Server6(_Server):
    address_family = socket.AF_INET6


class _Handler(_SilentHandler):
    def setup(self):
        self.request.settimeout(self.server.request_deadline_s)
        if hasattr(self.request, "do_handshake"):
            self.request.do_handshake()
        super().setup()


def serve(metrics: HealthMetrics, port: int, address: str = "127.0.0.1", *,
          certfile: str = "", keyfile: str = "", client_cafile: str = "",
          request_deadline_s: float = REQUEST_DEADLINE_S,
          max_connections: int = MAX_CONNECTIONS):
    """Start the endpoint in a thread; return (server, thread); port 0 picks a free one.

    With certfile and keyfile it speaks HTTPS only (TLS 1.2 or later); with client_cafile too,
    a scraper must present a certificate that CA signed (mutual TLS). Each connection has its
    own thread, at most `max_connections` at once (a new one beyond drops the oldest), each
    dropped `request_deadline_s` after it was accepted (server.dropped counts them)."""
    if bool(certfile) != bool(keyfile):
        raise ValueError("TLS needs both certfile and keyfile (PEM)")
    if client_cafile and not certfile:
        raise ValueError("client_cafile (client certificates) needs TLS: set certfile and "
                         "keyfile")
    for name, path in (("certfile", certfile), ("keyfile", keyfile),
                       ("client_cafile", client_cafile)):
        if path and not Path(path).is_file():
            raise ValueError(f"{name} {path}: no such file")
    if request_deadline_s <= 0 or max_connections < 1:
        raise ValueError(f"request_deadline_s {request_deadline_s} and max_connections "
                         f"{max_connections}: both must be positive")
    server_class = type("Bounded", (_Server6 if ":" in address else _Server,),
                        {"request_deadline_s": float(request_deadline_s),
                         "max_connections": int(max_connections)})
    httpd = make_server(address, port, make_wsgi_app(metrics.registry), server_class,
                        handler_class=_Handler)
    if certfile:
        context = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
        context.minimum_version = ssl.TLSVersion.TLSv1_2
        context.load_cert_chain(certfile, keyfile)
        if client_cafile:
            context.load_verify_locations(cafile=client_cafile)
            context.verify_mode = ssl.CERT_REQUIRED
        httpd.tls = context
    thread = threading.Thread(target=httpd.serve_forever, name="metrics", daemon=True)
    thread.start()
    return httpd, thread
