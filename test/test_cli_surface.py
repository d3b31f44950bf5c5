"""The command line and console scripts users and plant scripts call: kept exactly as they are."""

import argparse
import configparser
import re
from pathlib import Path

from robot_phm.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]

COMMANDS = {
    "demo": "--offline --out --loop --poses --sim-truth --time-scale --loops --fleet "
            "--record-inputs-only",
    "launch": "config --record --allow-unknown-parameters",
    "replay": "bag --json --robot --robot-id --history --min-poses --order --rig --target "
              "--record --namespace",
    "history": "--db --robot-id --fleet --threshold",
    "baseline": "action id --db",
    "model": "action id --db --robot-id --by --reason",
    "db": "action --db --writer --robot-id --reader",
    "urdf": "--robot --prefix",
    "calibrate": "measurements --robot --order --holdout --out --sigma-joint --sigma-pos "
                 "--sigma-rot --compliance --prior-sigma",
    "compare": "baseline new --joints --sigma-pos --sigma-rot --alpha --practical "
               "--as-measured --json",
    "validate": "model measurements --register --out",
    "predict": "model joints --out",
    "compensate": "model targets --out --robot --tool --near --allow-extrapolation "
                  "--accept-failed-checks",
    "export-kinematics": "model --format --out --robot --accept-failed-checks",
    "assess": "model --out",
    "plan": "--robot --cell --config --out --show --plot --poses --order --speed --table-height "
            "--check --budget --loop --sigmas",
    "opcua-user": "users_file name --password-stdin",
    "opcua-trust": "pki certificate --list --revoke",
    "measure": "left right --rig --target --stamp-left --stamp-right --exposure",
    "calibrate-rig": "images --target --board --out --free-k3 --distance --extent "
                     "--max-systematic",
    "bench": "what --robot --poses --time-scale --loops --total --repeats --baseline-loops "
             "--fits --user-rig --pairs --chain --noise --budget --bag --truth",
}
BENCHES = ["kinematics", "estimator", "stereo", "graph", "soak", "detection", "history",
           "coverage", "residuals", "compensation", "generalization", "check", "thermal"]
SCRIPTS = {
    "robot-phm": "robot_phm.cli:main",
    "stereo_camera": "robot_phm.nodes.stereo_camera:main",
    "sim_camera_driver": "robot_phm.nodes.sim_camera_driver:main",
    "compensator": "robot_phm.nodes.compensator:main",
    "joint_state_bridge": "robot_phm.nodes.joint_state_bridge:main",
    "loop_executor": "robot_phm.nodes.loop_executor:main",
    "health_estimator": "robot_phm.nodes.health_estimator:main",
    "bag_recorder": "robot_phm.nodes.recorder:main",
    "opcua_server": "robot_phm.nodes.dashboards:opcua_main",
    "metrics_exporter": "robot_phm.nodes.dashboards:metrics_main",
    "foxglove_bridge": "robot_phm.nodes.dashboards:foxglove_main",
}


def _commands(parser) -> dict:
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return {name: " ".join(a.option_strings[0] if a.option_strings else a.dest
                           for a in command._actions if not isinstance(a, argparse._HelpAction))
            for name, command in sub.choices.items()}, sub


def test_every_command_and_flag_is_kept():
    commands, sub = _commands(build_parser())
    assert commands == COMMANDS
    bench = next(a for a in sub.choices["bench"]._actions if a.dest == "what")
    assert list(bench.choices) == BENCHES
    for name, command in sub.choices.items():
        assert command.get_default("func") is not None, name


def test_every_console_script_is_kept_and_resolves():
    import importlib

    text = (ROOT / "setup.py").read_text()
    found = dict(re.findall(r'"([\w-]+) = ([\w.]+:\w+)"', text))
    assert found == SCRIPTS
    for target in found.values():
        module, function = target.split(":")
        assert callable(getattr(importlib.import_module(module), function)), target
    assert configparser.ConfigParser().read(ROOT / "setup.cfg")
