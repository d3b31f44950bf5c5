"""The rtde backend of the joint-state bridge: a UR controller through ur_rtde.

RTDEReceiveInterface streams actual_q/actual_qd with the controller's timestamp at 125 Hz (CB3)
or 500 Hz (e-Series); RTDEControlInterface sends moveJ/moveL/stopJ. Controller timestamps are
mapped onto the node's clock with the smallest observed offset (the least-delayed sample).
"""

from __future__ import annotations

import time

import numpy as np

from ..kinematics import forward
from ..kinematics.robots import RobotModel
from .samples import JointSample

VARIABLES = ["timestamp", "actual_q", "actual_qd", "robot_mode", "safety_mode",
             "runtime_state", "robot_status_bits", "safety_status_bits", "joint_temperatures",
             "speed_scaling"]
# The payload set on the controller: RTDE has it from CB3 3.11 / e-Series 5.5 on; an older
# controller refuses a recipe that names it, and the bridge then connects without it.
PAYLOAD = "payload"
# RTDE robot_mode values (UR's RTDE guide).
ROBOT_MODES = {-1: "NO_CONTROLLER", 0: "DISCONNECTED", 1: "CONFIRM_SAFETY", 2: "BOOTING",
               3: "POWER_OFF", 4: "POWER_ON", 5: "IDLE", 6: "BACKDRIVE", 7: "RUNNING",
               8: "UPDATING_FIRMWARE"}


class RtdeRobot:
    """A UR arm over RTDE with the backend interface: poll, command, stop, state, close."""

    def __init__(self, host: str, *, frequency: float = 125.0, control: bool = True,
                 robot: RobotModel | None = None, joint_speed: float = 1.05,
                 joint_acceleration: float = 1.4, linear_speed: float = 0.25,
                 linear_acceleration: float = 1.2, clock=time.monotonic):
        import rtde_receive

        self.has_payload = True
        try:
            self.receive = rtde_receive.RTDEReceiveInterface(host, frequency,
                                                             VARIABLES + [PAYLOAD])
        except RuntimeError:
            try:
                self.receive = rtde_receive.RTDEReceiveInterface(host, frequency, VARIABLES)
                self.has_payload = False
            except RuntimeError as exc:
                raise RuntimeError(f"RTDE: cannot connect to {host}:30004 ({exc})") from None
        self.control = None
        if control:
            import rtde_control

            self.control = rtde_control.RTDEControlInterface(host)
        self.robot = robot
        self.joint_speed, self.joint_acceleration = joint_speed, joint_acceleration
        self.linear_speed, self.linear_acceleration = linear_speed, linear_acceleration
        self.clock = clock
        self._offset = None
        self._last = None
        self._qd = np.zeros(6)

    def poll(self) -> list[JointSample]:
        if not self.receive.isConnected():
            return []
        stamp = self.receive.getTimestamp()
        if stamp == self._last:
            return []
        self._last = stamp
        offset = self.clock() - stamp
        self._offset = offset if self._offset is None else min(self._offset, offset)
        q = np.array(self.receive.getActualQ())
        self._qd = np.array(self.receive.getActualQd())
        return [JointSample(stamp + self._offset, q, self._qd.copy(),
                            temperatures=np.array(self.receive.getJointTemperatures()),
                            speed_scaling=float(self.receive.getSpeedScaling()),
                            payload_kg=(float(self.receive.getPayload()) if self.has_payload
                                        else None))]

    def command(self, points: np.ndarray, times: np.ndarray) -> str | None:
        """moveJ to a single point; a sampled straight line becomes moveL to its end pose."""
        if self.control is None:
            return "control is disabled (parameter control: false)"
        if not self.receive.isConnected():
            return "not connected to the controller"
        points = np.atleast_2d(points)
        if len(points) == 1 or self.robot is None:
            ok = self.control.moveJ([float(v) for v in points[-1]], self.joint_speed,
                                    self.joint_acceleration, True)
        else:
            pose = forward(self.robot, points[-1])
            from scipy.spatial.transform import Rotation

            target = [*map(float, pose[:3, 3]),
                      *map(float, Rotation.from_matrix(pose[:3, :3]).as_rotvec())]
            ok = self.control.moveL(target, self.linear_speed, self.linear_acceleration, True)
        return None if ok else "the controller refused the motion"

    def stop(self) -> None:
        if self.control is not None:
            self.control.stopJ(2.0)

    def state(self) -> dict:
        connected = bool(self.receive.isConnected())
        if not connected:
            return {"connected": False, "mode": "DISCONNECTED", "protective_stop": False,
                    "emergency_stop": False, "moving": False}
        return {"connected": True, "mode": ROBOT_MODES.get(int(self.receive.getRobotMode()),
                                                           "UNKNOWN"),
                "protective_stop": bool(self.receive.isProtectiveStopped()),
                "emergency_stop": bool(self.receive.isEmergencyStopped()),
                "moving": bool(np.max(np.abs(self._qd)) > 1e-3)}

    def close(self) -> None:
        if self.control is not None:
            self.control.disconnect()
        self.receive.disconnect()
