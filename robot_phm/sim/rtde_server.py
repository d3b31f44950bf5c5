"""A small RTDE protocol server (Universal Robots' Real-Time Data Exchange, protocol v2).

It speaks enough of the protocol for RTDE clients such as ur_rtde's RTDEReceiveInterface:
protocol version, controller version, output and input setup, start/pause, data packages at the
requested frequency with values from a `state()` callback, and input packages handed to
`on_inputs`. ControllerEmulator adds the dashboard and script ports and carries out the moveJ,
moveL and stop commands of ur_rtde's control script on a simulated cell. Used to test the rtde
backend on loopback, and to serve the simulated cell to RTDE tools.
"""

from __future__ import annotations

import select
import socket
import struct
import sys
import threading
import time

import numpy as np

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
    "actual_execution_time": "DOUBLE", "joint_temperatures": "VECTOR6D", "payload": "DOUBLE",
}
VARIABLE_TYPES.update({
    "standard_digital_output_mask": "UINT8", "standard_digital_output": "UINT8",
    "configurable_digital_output_mask": "UINT8", "configurable_digital_output": "UINT8",
    "tool_digital_output_mask": "UINT8", "tool_digital_output": "UINT8",
    "standard_analog_output_mask": "UINT8", "standard_analog_output_type": "UINT8",
    "standard_analog_output_0": "DOUBLE", "standard_analog_output_1": "DOUBLE",
    "speed_slider_mask": "UINT32", "speed_slider_fraction": "DOUBLE",
    "input_bit_registers0_to_31": "UINT32", "input_bit_registers32_to_63": "UINT32",
    "external_force_torque": "VECTOR6D",
})
_REGISTER_TYPES = (("input_int_register_", "INT32"), ("output_int_register_", "INT32"),
                   ("input_double_register_", "DOUBLE"), ("output_double_register_", "DOUBLE"),
                   ("input_bit_register_", "BOOL"), ("output_bit_register_", "BOOL"))
_PACK = {"DOUBLE": ">d", "VECTOR6D": ">6d", "INT32": ">i", "UINT32": ">I", "UINT8": ">B",
         "VECTOR6INT32": ">6i", "UINT64": ">Q", "BOOL": ">?"}


def variable_type(name: str) -> str:
    """Return the RTDE type of a variable name, or NOT_FOUND."""
    if name in VARIABLE_TYPES:
        return VARIABLE_TYPES[name]
    for prefix, kind in _REGISTER_TYPES:
        if name.startswith(prefix) and name[len(prefix):].isdigit():
            return kind
    return "NOT_FOUND"


def _unpack(types: list[str], data: bytes) -> list:
    values, offset = [], 0
    for kind in types:
        fmt = _PACK[kind]
        size = struct.calcsize(fmt)
        chunk = struct.unpack(fmt, data[offset:offset + size])
        values.append(list(chunk) if len(chunk) > 1 else chunk[0])
        offset += size
    return values


def _packet(kind: int, payload: bytes = b"") -> bytes:
    return struct.pack(">HB", 3 + len(payload), kind) + payload


class _TcpService:
    """A loopback TCP service that hands each client connection to `handle(conn)` in a thread."""

    def __init__(self, port: int, handle, host: str = "127.0.0.1"):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.bind((host, port))
        self.sock.listen(4)
        self.sock.settimeout(0.2)
        self.handle = handle
        self.running = True
        self.thread = threading.Thread(target=self._accept, daemon=True)
        self.thread.start()

    def _accept(self) -> None:
        while self.running:
            try:
                conn, _ = self.sock.accept()
            except (socket.timeout, OSError):
                continue
            threading.Thread(target=self._run, args=(conn,), daemon=True).start()

    def _run(self, conn) -> None:
        try:
            self.handle(conn)
        except (ConnectionError, OSError):
            pass
        finally:
            conn.close()

    def close(self) -> None:
        self.running = False
        self.sock.close()
        self.thread.join(timeout=2.0)


class RtdeServer:
    """Serve RTDE on (host, port); state() returns {variable: value} for each data package."""

    def __init__(self, state, host: str = "127.0.0.1", port: int = 30004, on_inputs=None,
                 controller_version=(5, 11, 0, 0), verbose: bool = False):
        self.verbose = verbose
        self.on_inputs = on_inputs
        self.state = state
        self.controller_version = controller_version
        self.service = _TcpService(port, self._serve, host)
        self.address = self.service.sock.getsockname()

    @property
    def running(self) -> bool:
        return self.service.running

    def close(self) -> None:
        self.service.close()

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
        input_recipes: list[tuple[list[str], list[str]]] = []
        period, next_send, streaming = 1 / 125, 0.0, False
        while self.running:
            wait = max(0.0, next_send - time.monotonic()) if streaming else 0.05
            readable, _, _ = select.select([conn], [], [], wait)
            if streaming and time.monotonic() >= next_send:
                conn.sendall(_packet(DATA_PACKAGE, bytes([1]) + self._values(recipe)))
                next_send = max(next_send + period, time.monotonic() - period)
            if not readable:
                continue
            size, kind = struct.unpack(">HB", self._read(conn, 3))
            payload = self._read(conn, size - 3)
            if self.verbose:
                print(f"rtde server: got {chr(kind)!r} {payload[:80]!r}", file=sys.stderr,
                      flush=True)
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
                types = [variable_type(v) for v in recipe]
                conn.sendall(_packet(kind, bytes([1]) + ",".join(types).encode()))
            elif kind == SETUP_INPUTS:
                names = [v for v in payload.decode().split(",") if v]
                types = [variable_type(v) for v in names]
                if self.on_inputs is None or "NOT_FOUND" in types:
                    conn.sendall(_packet(kind, bytes([0]) + ",".join(types).encode()))
                else:
                    input_recipes.append((names, types))
                    conn.sendall(_packet(kind, bytes([len(input_recipes)])
                                         + ",".join(types).encode()))
            elif kind == DATA_PACKAGE and self.on_inputs is not None:
                recipe_id = payload[0]
                if 1 <= recipe_id <= len(input_recipes):
                    names, types = input_recipes[recipe_id - 1]
                    self.on_inputs(dict(zip(names, _unpack(types, payload[1:]))))
            elif kind == START:
                streaming, next_send = True, time.monotonic()
                conn.sendall(_packet(kind, bytes([1])))
            elif kind == PAUSE:
                streaming = False
                conn.sendall(_packet(kind, bytes([1])))

    def _values(self, recipe: list[str]) -> bytes:
        state = self.state()
        out = b""
        for name in recipe:
            kind = variable_type(name)
            value = state.get(name, 0)
            out += struct.pack(_PACK[kind], *value) if kind.startswith("VECTOR") else struct.pack(
                _PACK[kind], value)
        return out


# ur_rtde's control script: input_int_register_0 carries the command, output_int_register_0 the
# script's state (1 ready for a command, 2 done with it); the client clears with NO_CMD.
NO_CMD, MOVEJ, MOVEL, STOPL, STOPJ, STOP_SCRIPT = 0, 1, 3, 33, 34, 255
READY, DONE = 1, 2


class ControllerEmulator:
    """A UR controller stand-in on loopback: RTDE (30004), dashboard (29999), script (30003).

    The simulated cell moves when ur_rtde's RTDEControlInterface sends moveJ, moveL or stopJ
    through RTDE input registers, after it has uploaded its control script to port 30003.
    """

    def __init__(self, sim, *, rtde_port: int = 30004, dashboard_port: int = 29999,
                 script_port: int = 30003, protective_stop_after: float | None = None,
                 verbose: bool = False, payload_kg: float = 0.0):
        self.sim = sim
        self.payload_kg = float(payload_kg)          # what the controller is set to carry
        self.lock = threading.Lock()
        self.sample = sim.step()
        self.program_running = False
        self.control_state = 0
        self.pending_sync = False
        self.commands: list[str] = []
        self.protective_stop_after = protective_stop_after
        self.rtde = RtdeServer(self._state, port=rtde_port, on_inputs=self._on_inputs,
                               verbose=verbose)
        self.dashboard = _TcpService(dashboard_port, self._dashboard)
        self.script = _TcpService(script_port, self._script)

    def close(self) -> None:
        for service in (self.rtde, self.dashboard, self.script):
            service.close()

    def advance(self, until: float) -> None:
        """Step the simulation up to simulated time `until` (s)."""
        with self.lock:
            while self.sim.t < until:
                self.sample = self.sim.step()
                stop = self.protective_stop_after
                if stop is not None and self.sim.t >= stop and not self.sim.protective_stop:
                    self.sim.protective_stop = "protective stop (emulated)"
                    self.sim.stop()
            if self.pending_sync and not self.sim.moving:
                self.pending_sync, self.control_state = False, DONE

    def _state(self) -> dict:
        with self.lock:
            sample, sim = self.sample, self.sim
            stopped = sim.protective_stop is not None
            return {"timestamp": sample.stamp, "actual_q": sample.q, "actual_qd": sample.qd,
                    "target_q": sim.q_cmd, "target_qd": sim.qd_cmd,
                    "robot_mode": 7, "safety_mode": 3 if stopped else 1,
                    "runtime_state": 2 if self.program_running else 1,
                    "robot_status_bits": 0b01 | (0b10 if self.program_running else 0),
                    "safety_status_bits": (1 << 2) if stopped else 1,
                    "output_int_register_0": self.control_state,
                    "speed_scaling": 1.0, "target_speed_fraction": 1.0,
                    # a simulated arm without a thermal truth stands at its reference
                    "joint_temperatures": (sample.temperatures if sample.temperatures is not None
                                           else np.full(6, 20.0)),
                    "payload": self.payload_kg}

    def _on_inputs(self, inputs: dict) -> None:
        if "input_int_register_0" not in inputs:
            return
        cmd = int(inputs["input_int_register_0"])
        doubles = [inputs.get(f"input_double_register_{i}", 0.0) for i in range(8)]
        asynchronous = int(inputs.get("input_int_register_1", 0)) == 1
        with self.lock:
            if cmd == NO_CMD:
                if not self.pending_sync:
                    self.control_state = READY if self.program_running else 0
                return
            if self.control_state != READY:
                return
            self.commands.append({MOVEJ: "moveJ", MOVEL: "moveL", STOPJ: "stopJ",
                                  STOPL: "stopL", STOP_SCRIPT: "stopScript"}.get(cmd, str(cmd)))
            if cmd == MOVEJ:
                refused = self.sim.command([doubles[:6]], [0.0])
            elif cmd == MOVEL:
                refused = self._move_linear(doubles[:6])
            elif cmd in (STOPJ, STOPL):
                self.sim.stop()
                refused = None
            elif cmd == STOP_SCRIPT:
                self.program_running, refused = False, None
            else:
                refused = None
            if refused:
                self.sim.protective_stop = refused     # a real controller faults the program
            if cmd in (MOVEJ, MOVEL) and not asynchronous and not refused:
                self.pending_sync = True
            else:
                self.control_state = DONE

    def _move_linear(self, pose) -> str | None:
        from scipy.spatial.transform import Rotation

        from ..kinematics.se3 import make_transform
        from ..planning.segments import linear_path

        target = make_transform(Rotation.from_rotvec(pose[3:]).as_matrix(), pose[:3])
        path, info = linear_path(self.sim.robot, self.sim.q_cmd, target)
        if path is None:
            return f"moveL: {info}"
        return self.sim.command(path[1:], np.zeros(len(path) - 1))

    def _dashboard(self, conn) -> None:
        conn.sendall(b"Connected: Universal Robots Dashboard Server\n")
        replies = {"polyscopeversion": "URSoftware 5.11.0.108249 (Jan 01 2021)",
                   "get serial number": "20215500001", "is in remote control": "true",
                   "robotmode": "Robotmode: RUNNING", "safetystatus": "Safetystatus: NORMAL",
                   "safetymode": "Safetymode: NORMAL", "stop": "Stopped",
                   "programstate": "PLAYING", "get robot model": "UR3"}
        buffer = b""
        while self.rtde.running:
            chunk = conn.recv(1024)
            if not chunk:
                return
            buffer += chunk
            while b"\n" in buffer:
                line, buffer = buffer.split(b"\n", 1)
                text = line.decode(errors="replace").strip().lower()
                if text == "running":
                    reply = f"Program running: {'true' if self.program_running else 'false'}"
                elif text == "stop":
                    with self.lock:
                        self.program_running = False
                    reply = "Stopped"
                else:
                    reply = replies.get(text, "")
                conn.sendall(reply.encode() + b"\n")

    def _script(self, conn) -> None:
        conn.settimeout(0.5)
        received = b""
        while self.rtde.running:
            try:
                chunk = conn.recv(65536)
            except socket.timeout:
                if received:
                    with self.lock:   # the whole script arrived: it runs and is ready
                        self.program_running, self.control_state = True, READY
                    received = b""
                continue
            if not chunk:
                break
            received += chunk
        if received:
            with self.lock:
                self.program_running, self.control_state = True, READY


def serve_sim_cell(seconds: float | None = None, protective_stop_after: float | None = None,
                   verbose: bool = False) -> None:
    """Serve the default simulated UR3 cell as a controller in real time (RTDE and control).

    ur_rtde's clients hold the GIL while they connect and wait, so the emulator must run in its
    own process: `python -m robot_phm.sim.rtde_server [--seconds S]`.
    """
    from ..io.config_file import config_path
    from ..planning.cell import load_cell
    from .cell import SimCell
    from .truth import load_sim_truth

    cell = load_cell(config_path("ur3_cell.yaml"))
    sim = SimCell(cell, load_sim_truth(config_path("sim_truth.yaml"), cell), rate=500.0)
    emulator = ControllerEmulator(sim, protective_stop_after=protective_stop_after,
                                  verbose=verbose)
    print(f"UR controller emulator on 127.0.0.1 (RTDE {emulator.rtde.address[1]}, dashboard "
          "29999, script 30003)", flush=True)
    started = time.monotonic()
    try:
        while seconds is None or time.monotonic() - started < seconds:
            emulator.advance(time.monotonic() - started)
            time.sleep(0.001)
    except KeyboardInterrupt:
        pass
    finally:
        if emulator.commands:
            print(f"commands: {', '.join(emulator.commands)}", flush=True)
        emulator.close()
        sim.close()


if __name__ == "__main__":
    import argparse

    parser = argparse.ArgumentParser(description=serve_sim_cell.__doc__.splitlines()[0])
    parser.add_argument("--verbose", action="store_true")
    parser.add_argument("--seconds", type=float)
    parser.add_argument("--protective-stop-after", type=float,
                        help="report a protective stop from this simulated time (s)")
    args = parser.parse_args()
    serve_sim_cell(args.seconds, args.protective_stop_after, args.verbose)
