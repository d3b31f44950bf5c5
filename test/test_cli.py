import os
import subprocess
import sys
import xml.etree.ElementTree as ET


from robot_phm.cli import main


def test_urdf_command_prints_a_parsable_robot(capsys):
    assert main(["urdf", "--robot", "ur5", "--prefix", "arm_"]) == 0
    root = ET.fromstring(capsys.readouterr().out)
    joints = [j.get("name") for j in root.iter("joint") if j.get("type") == "revolute"]
    assert joints[0] == "arm_shoulder_pan_joint" and len(joints) == 6
    assert root.find("link[@name='tool0']") is not None


def test_unknown_robot_is_a_clear_error_with_exit_2(capsys):
    assert main(["urdf", "--robot", "ur7"]) == 2
    err = capsys.readouterr().err
    assert "unknown robot 'ur7'" in err and "ur3e" in err


def test_demo_names_the_worn_joint(capsys):
    assert main(["demo", "--offline"]) == 0
    out = capsys.readouterr().out
    assert "Largest contribution: joint 2 (shoulder_lift_joint)" in out


def test_demo_figures_are_the_injected_wear():
    from rich.console import Console

    from robot_phm.demos import offline as demo

    result = demo.offline(Console(file=open(os.devnull, "w")))
    assert result["worst_joint"] == 2
    # A 0.2-0.65 mrad shoulder-lift error on a ~0.45 m lever: tenths of a millimetre.
    assert 2e-5 < result["statistics"]["position_3d"]["mean"] < 5e-4
    assert result["poses"] > 1000
    assert result["identified"]["root_cause_joint"] == 2
    assert abs(result["identified"]["mean_m"] - result["identified"]["truth_mean_m"]) < 2e-5


def test_installed_console_script_runs():
    script = os.path.join(os.path.dirname(sys.executable), "robot-phm")
    out = subprocess.run([script, "urdf"], capture_output=True, text=True, timeout=60, check=True)
    assert out.stdout.startswith("<?xml")
