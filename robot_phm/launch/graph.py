"""`robot-phm launch CONFIG.yaml`: the graph as separate processes (launch_ros is not on PyPI).

Each node gets a parameter file written from the config; its output is prefixed with its name.
Ctrl-C or SIGTERM stops every node (SIGINT, then SIGKILL after a grace period). The nodes that
measure (bridge, camera, executor, estimator) are required: when one exits on its own, the
launcher says which and with what status, and stops the others (ROS 2 launch's
`on_exit=Shutdown()`). A dashboard or a recorder is optional: when it exits, the launcher says
which, with its status and last words, and the measurement goes on. A launch file's `required:
true|false` on a node overrides its kind's default. A node never outlives the launcher: it asks
the kernel for SIGTERM when its parent dies (PR_SET_PDEATHSIG), so even a SIGKILLed launcher
leaves no node behind.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from ..io.config_file import ConfigError, load_yaml
from ..io.process import PARENT_ENV
from ..storage.backends import has_password, is_url, redacted
from .check import check_parameters

LAUNCH_FORMAT = "robot_phm.launch"
EXECUTABLES = ("joint_state_bridge", "stereo_camera", "loop_executor", "health_estimator",
               "bag_recorder", "opcua_server", "metrics_exporter", "foxglove_bridge",
               "sim_camera_driver", "compensator")


# The nodes that measure: without one of them no assessment can be made, so the graph stops.
MEASURING = ("joint_state_bridge", "stereo_camera", "loop_executor", "health_estimator")
NODE_KEYS = ("name", "executable", "parameters", "namespace", "required")

_NAMESPACE = re.compile(r"^(/[A-Za-z_][A-Za-z0-9_]*)+$")


@dataclass
class NodeSpec:
    name: str
    executable: str
    parameters: dict = field(default_factory=dict)
    namespace: str = ""               # "/cell_a": the node's cell; "" the root namespace
    required: bool | None = None      # None: required if it measures (MEASURING)

    def __post_init__(self):
        if self.required is None:
            self.required = self.executable in MEASURING

    @property
    def label(self) -> str:
        """The node as the launcher names it: cell_a/health_estimator, or health_estimator."""
        return f"{self.namespace.lstrip('/')}/{self.name}" if self.namespace else self.name


def load_launch(path, *, allow_unknown_parameters: bool = False) -> tuple[list[NodeSpec], dict]:
    """Return the node specs and extra environment of a robot_phm.launch file.

    A parameter that no node declares is an error (most likely misspelt: the node would run on
    its default); allow_unknown_parameters makes it a warning.
    """
    doc = load_yaml(path, LAUNCH_FORMAT)
    specs = []
    for item in doc.sections("nodes"):
        unknown = sorted(set(item.data) - set(NODE_KEYS))
        if unknown:
            raise ConfigError(f"{item.where}: unknown key(s) {', '.join(unknown)}; a node has "
                              f"{', '.join(NODE_KEYS)}")
        executable = item.text("executable", choices=EXECUTABLES)
        params = item.data.get("parameters") or {}
        if not isinstance(params, dict):
            raise ConfigError(f"{item.where}.parameters: expected a mapping")
        namespace = item.text("namespace", "")
        if namespace:
            namespace = "/" + namespace.strip("/")
            if not _NAMESPACE.match(namespace):
                raise ConfigError(f"{item.where}.namespace: {namespace!r} is not a ROS namespace "
                                  "(letters, digits and _ between slashes, e.g. /cell_a)")
        specs.append(NodeSpec(item.text("name", executable), executable, dict(params),
                              namespace, item.flag("required", executable in MEASURING)))
    names = [s.label for s in specs]
    if len(set(names)) != len(names):
        raise ConfigError(f"{path}: node names must be unique within a namespace, got {names}")
    errors, unknown = check_parameters(specs)
    warnings = []
    if allow_unknown_parameters:
        warnings = [f"{u}; ROS ignores it" for u in unknown]
    elif unknown:
        errors += unknown[:-1] + [f"{unknown[-1]}; a name no node declares is refused "
                                  "(--allow-unknown-parameters lets such names through)"]
    for spec in specs:
        for key, value in spec.parameters.items():
            if isinstance(value, str) and is_url(value) and has_password(value):
                errors.append(f"{spec.label}.{key}: {redacted(value)}: a password in a URL; "
                              "credentials never go in a launch file (for a history: "
                              "PGPASSWORD, a password file or a service file)")
    for warning in warnings:
        print(f"robot-phm launch: warning: {path}: {warning}", file=sys.stderr)
    if errors:
        raise ConfigError(f"{path}: " + "; ".join(errors))
    env = {str(k): str(v) for k, v in (doc.data.get("environment") or {}).items()}
    return specs, env


@dataclass
class Exit:
    """A node that exited: its label, exit status, whether the graph needs it, its last lines."""

    name: str
    status: int
    required: bool
    last_words: list[str]

    def describe(self) -> str:
        words = f"; its last words: {' | '.join(self.last_words)}" if self.last_words else ""
        kind = "node" if self.required else "optional node"
        return f"{kind} {self.name} exited with status {self.status}{words}"


class Graph:
    """Running node processes with prefixed output."""

    LAST_WORDS = 3                      # lines of a node's output kept to say why it exited

    def __init__(self, specs: list[NodeSpec], env: dict | None = None, *, out=None,
                 grace: float = 10.0):
        self.specs, self.grace = specs, grace
        self.out = out or sys.stdout
        self.env = {**os.environ, **(env or {}), PARENT_ENV: str(os.getpid())}
        self.tmp = tempfile.TemporaryDirectory(prefix="robot_phm_launch_")
        self.procs: dict[str, subprocess.Popen] = {}
        self.required = {s.label: s.required for s in specs}
        self.tails: dict[str, deque] = {}
        self.reported: set[str] = set()
        self.failed: Exit | None = None
        self.threads: list[threading.Thread] = []
        self.print_lock = threading.Lock()

    def start(self) -> None:
        bin_dir = Path(sys.executable).parent
        for spec in self.specs:
            params = Path(self.tmp.name) / f"{spec.label.replace('/', '.')}.yaml"
            # One node per process, so the wildcard section is that node's.
            params.write_text(yaml.safe_dump({"/**": {"ros__parameters": spec.parameters}}))
            args = [str(bin_dir / spec.executable), "--ros-args", "--params-file", str(params)]
            if spec.name != spec.executable:
                args += ["-r", f"__node:={spec.name}"]
            if spec.namespace:
                # The cell's topics resolve under its namespace (topics.local); so does its
                # simulated clock, which rclpy's time source otherwise takes from /clock.
                args += ["-r", f"__ns:={spec.namespace}", "-r", f"/clock:={spec.namespace}/clock"]
            proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                    env=self.env, text=True, bufsize=1, start_new_session=True)
            self.procs[spec.label] = proc
            self.tails[spec.label] = deque(maxlen=self.LAST_WORDS)
            thread = threading.Thread(target=self._pump, args=(spec.label, proc), daemon=True,
                                      name=spec.label)
            thread.start()
            self.threads.append(thread)

    def _pump(self, name: str, proc: subprocess.Popen) -> None:
        for line in proc.stdout:
            if line.strip():
                self.tails[name].append(line.strip())
            with self.print_lock:
                self.out.write(f"[{name}] {line}")
                self.out.flush()

    def exits(self) -> list[Exit]:
        """Return the nodes that exited since the last call (each once)."""
        found = []
        for name, proc in self.procs.items():
            code = proc.poll()
            if code is not None and name not in self.reported:
                self.reported.add(name)
                # Its last lines are in once its output has closed (the pump reads to the end).
                next(t for t in self.threads if t.name == name).join(timeout=2)
                found.append(Exit(name, code, self.required[name], list(self.tails[name])))
        return found

    def dead(self, note=None) -> Exit | None:
        """Return the first required node that has exited, if any; an optional node's exit is
        told to note(text) once (default: this graph's output) and the graph goes on."""
        for gone in self.exits():
            if gone.required:
                self.failed = self.failed or gone
            else:
                (note or self._note)(f"{gone.describe()}; the measurement goes on")
        return self.failed

    def _note(self, text: str) -> None:
        with self.print_lock:
            self.out.write(f"robot-phm launch: {text}\n")
            self.out.flush()

    def stop(self) -> dict[str, int]:
        """Stop the nodes (SIGINT, SIGKILL after the grace period); recorders go last so that
        they keep what the others said until the end."""
        codes = {}
        recorders = [s.label for s in self.specs if s.executable == "bag_recorder"]
        for group in ([n for n in self.procs if n not in recorders], recorders):
            for name in group:
                if self.procs[name].poll() is None:
                    self.procs[name].send_signal(signal.SIGINT)
            deadline = time.monotonic() + self.grace
            for name in group:
                proc = self.procs[name]
                try:
                    codes[name] = proc.wait(timeout=max(0.1, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    proc.kill()
                    codes[name] = proc.wait(timeout=5)
        for thread in self.threads:
            thread.join(timeout=2)
        self.tmp.cleanup()
        return codes

    def __enter__(self):
        self.start()
        return self

    def __exit__(self, *exc):
        self.stop()


def launch(config, *, record: str | None = None, out=None,
           allow_unknown_parameters: bool = False) -> int:
    """Run the graph until Ctrl-C or a required node exits; return 0 on Ctrl-C, 1 when a
    required node died."""
    specs, env = load_launch(config, allow_unknown_parameters=allow_unknown_parameters)
    if record:
        specs.append(NodeSpec("bag_recorder", "bag_recorder", {
            "path": str(Path(record) / time.strftime("run_%Y%m%d_%H%M%S.mcap")),
            "use_sim_time": any(s.parameters.get("use_sim_time") for s in specs)}))
    graph = Graph(specs, env, out=out)

    def interrupt(signum, frame):
        raise KeyboardInterrupt
    # Set explicitly: a launcher started in the background inherits SIGINT ignored, and a
    # service manager stops it with SIGTERM; both must stop the graph in order.
    previous = {sig: signal.signal(sig, interrupt) for sig in (signal.SIGINT, signal.SIGTERM)}
    graph.start()
    status = 0
    try:
        while True:
            dead = graph.dead(note=lambda text: print(f"robot-phm launch: {text}",
                                                      file=sys.stderr))
            if dead:
                print(f"robot-phm launch: {dead.describe()}; stopping the others",
                      file=sys.stderr)
                status = 1
                break
            time.sleep(0.2)
    except KeyboardInterrupt:
        print("robot-phm launch: stopping", file=sys.stderr)
    finally:
        signal.signal(signal.SIGINT, signal.SIG_IGN)      # a second Ctrl-C must not orphan nodes
        graph.stop()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return status
