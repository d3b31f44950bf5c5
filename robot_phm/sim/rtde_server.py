"""A small RTDE protocol server (Universal Robots' Real-Time Data Exchange, protocol v2).

It speaks enough of the protocol for RTDE clients such as ur_rtde's RTDEReceiveInterface:
protocol version, controller version, output setup, start/pause and data packages at the
requested frequency, with values from a `state()` callback. Used to test the rtde backend on
loopback, and to serve the simulated cell to RTDE tools. Not a controller: no inputs are executed.
"""

from __future__ import annotations

import select
import socket
import struct
import threading
import sys
import time

REQUEST_PROTOCOL_VERSION = ord("V")
GET_URCONTROL_VERSION = ord("v")
TEXT_MESSAGE = ord("M")
DATA_PACKAGE = ord("U")
SETUP_OUTPUTS = ord("O")
SETUP_INPUTS = ord("I")
START = ord("S")
PAUSE = ord("P")

# Output variables this server knows, with their RTDE types (RTDE guide).
VARIABLE_TYPES = {
    "timestamp": "DOUBLE", "actual_q": "VECTOR6D", "actual_qd": "VECTOR6D",
    "target_q": "VECTOR6D", "target_qd": "VECTOR6D", "actual_TCP_pose": "VECTOR6D",
    "robot_mode": "INT32", "safety_mode": "INT32", "runtime_state": "UINT32",
    "robot_status_bits": "UINT32", "safety_status_bits": "UINT32", "speed_scaling": "DOUBLE",
    "target_speed_fraction": "DOUBLE", "joint_mode": "VECTOR6INT32",
    "actual_execution_time": "DOUBLE",
}
_PACK = {"DOUBLE": ">d", "VECTOR6D": ">6d", "INT32": ">i", "UINT32": ">I",
         "VECTOR6INT32": ">6i", "UINT64": ">Q", "BOOL": ">?"}


def _packet(kind: int, payload: bytes = b"") -> bytes:
    return struct.pack(">HB", 3 + len(payload), kind) + payload


class RtdeServer:
    """Serve RTDE on (host, port); state() returns {variable: value} for each data package."""

    def __init__(self, state, host: str = "127.0.0.1", port: int = 30004,
                 controller_version=(5, 11, 0, 0), verbose: bool = False):
        self.verbose = verbose
        self.state = state
        self.controller_version = controller_version
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.bind((host, port))
        self.sock.listen(4)
        self.address = self.sock.getsockname()
        self.running = True
        self.clients = 0
        self.packages_sent = 0
        self.log: list[str] = []
        self._threads = [threading.Thread(target=self._accept, daemon=True)]
        self._threads[0].start()

    def close(self) -> None:
        self.running = False
        try:
            self.sock.close()
        finally:
            for thread in self._threads:
                thread.join(timeout=2.0)

    def _accept(self) -> None:
        self.sock.settimeout(0.2)
        while self.running:
            try:
                conn, _ = self.sock.accept()
            except (socket.timeout, OSError):
                continue
            self.clients += 1
            thread = threading.Thread(target=self._serve, args=(conn,), daemon=True)
            self._threads.append(thread)
            thread.start()

    def _read(self, conn: socket.socket, n: int) -> bytes:
        data = b""
        while len(data) < n and self.running:
            try:
                chunk = conn.recv(n - len(data))
            except socket.timeout:
                continue
            if not chunk:
                raise ConnectionError("client closed")
            data += chunk
        return data

    def _serve(self, conn: socket.socket) -> None:
        conn.settimeout(0.05)
        recipe: list[str] = []
        period, next_send, streaming = 1 / 125, 0.0, False
        try:
            while self.running:
                wait = max(0.0, next_send - time.monotonic()) if streaming else 0.05
                readable, _, _ = select.select([conn], [], [], wait)
                if streaming and time.monotonic() >= next_send:
                    conn.sendall(_packet(DATA_PACKAGE, bytes([1]) + self._values(recipe)))
                    self.packages_sent += 1
                    next_send = max(next_send + period, time.monotonic() - period)
                if not readable:
                    continue
                size, kind = struct.unpack(">HB", self._read(conn, 3))
                payload = self._read(conn, size - 3)
                self.log.append(chr(kind))
                if self.verbose:
                    print(f"rtde server: got {chr(kind)!r} {payload[:80]!r}", file=sys.stderr, flush=True)
                if kind == REQUEST_PROTOCOL_VERSION:
                    (version,) = struct.unpack(">H", payload)
                    conn.sendall(_packet(kind, bytes([1 if version in (1, 2) else 0])))
                elif kind == GET_URCONTROL_VERSION:
                    conn.sendall(_packet(kind, struct.pack(">IIII", *self.controller_version)))
                elif kind == SETUP_OUTPUTS:
                    (frequency,) = struct.unpack(">d", payload[:8])
                    # ur_rtde ends the list with a comma
                    recipe = [v for v in payload[8:].decode().split(",") if v]
                    period = 1.0 / frequency if frequency > 0 else 1 / 125
                    types = [VARIABLE_TYPES.get(v, "NOT_FOUND") for v in recipe]
                    conn.sendall(_packet(kind, bytes([1]) + ",".join(types).encode()))
                elif kind == SETUP_INPUTS:
                    names = [v for v in payload.decode().split(",") if v]
                    conn.sendall(_packet(kind, bytes([0]) + ",".join(
                        "NOT_FOUND" for _ in names).encode()))
                elif kind == START:
                    streaming, next_send = True, time.monotonic()
                    conn.sendall(_packet(kind, bytes([1])))
                elif kind == PAUSE:
                    streaming = False
                    conn.sendall(_packet(kind, bytes([1])))
        except (ConnectionError, OSError):
            return
        finally:
            conn.close()

    def _values(self, recipe: list[str]) -> bytes:
        state = self.state()
        out = b""
        for name in recipe:
            kind = VARIABLE_TYPES[name]
            value = state.get(name, 0)
            out += struct.pack(_PACK[kind], *value) if kind.startswith("VECTOR") else struct.pack(
                _PACK[kind], value)
        return out


def serve_sim_cell(port: int = 30004, seconds: float | None = None,
                   protective_stop_after: float | None = None) -> None:
    """Serve the default simulated UR3 cell over RTDE in real time (holding its home pose).

    ur_rtde's client holds the GIL while it connects, so the server must run in its own
    process: `python -m robot_phm.sim.rtde_server [--port P] [--seconds S]`.
    """
    from ..io.config_file import config_path
    from ..planning.cell import load_cell
    from .cell import SimCell
    from .truth import load_sim_truth

    cell = load_cell(config_path("ur3_cell.yaml"))
    sim = SimCell(cell, load_sim_truth(config_path("sim_truth.yaml"), cell), rate=500.0)
    lock = threading.Lock()
    latest = {"sample": sim.step()}

    def state():
        with lock:
            sample = latest["sample"]
        stopped = protective_stop_after is not None and sample.stamp >= protective_stop_after
        return {"timestamp": sample.stamp, "actual_q": sample.q, "actual_qd": sample.qd,
                "target_q": sim.q_cmd, "robot_mode": 7, "safety_mode": 3 if stopped else 1,
                "runtime_state": 1, "robot_status_bits": 0b11,
                "safety_status_bits": (1 << 2) if stopped else 1}

    server = RtdeServer(state, port=port, verbose=bool(__import__("os").environ.get("RTDE_SERVER_VERBOSE")))
    print(f"RTDE server on {server.address[0]}:{server.address[1]}", flush=True)
    started = time.monotonic()
    try:
        while seconds is None or time.monotonic() - started < seconds:
            with lock:
                while sim.t < time.monotonic() - started:
                    latest["sample"] = sim.step()
            time.sleep(0.001)
    except KeyboardInterrupt:
        pass
    finally:
        server.close()
        sim.close()


if __name__ == "__main__":
    import argparse

    parser = argparse.ArgumentParser(description=serve_sim_cell.__doc__.splitlines()[0])
    parser.add_argument("--port", type=int, default=30004)
    parser.add_argument("--seconds", type=float)
    parser.add_argument("--protective-stop-after", type=float,
                        help="report a protective stop from this simulated time (s)")
    args = parser.parse_args()
    serve_sim_cell(args.port, args.seconds, args.protective_stop_after)
