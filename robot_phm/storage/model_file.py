"""model.json: an identified joint-error model that other tools can read without our code.

See docs/reference.md, "model.json", for the format; `FORMAT` and `VERSION` identify it.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..kinematics import RobotModel, is_urdf_spec, load_robot
from ..kinematics.se3 import quat_from_rotation
from ..model import ERROR_COMPONENTS, JointErrorModel, ParameterLayout
from .files import write_json_atomic

FORMAT = "robot_phm.joint_error_model"
VERSION = 1


@dataclass
class StoredModel:
    """A model with what the fit said about it."""

    model: JointErrorModel
    kind: str                                   # 'pose' or 'point'
    covariance: np.ndarray                      # (P, P) from the readings' random noise
    fit: dict = field(default_factory=dict)
    # (P, P) the share of errors all the loop's readings had in common (the rig calibration's),
    # None when the readings stated none; change tests leave it out (the same rig cancels)
    systematic_covariance: np.ndarray | None = None

    @property
    def total_covariance(self) -> np.ndarray:
        """Return what the model's figures are uncertain by: random plus systematic."""
        if self.systematic_covariance is None:
            return self.covariance
        return self.covariance + self.systematic_covariance


def _transform(t: np.ndarray) -> dict:
    return {"matrix": np.asarray(t).tolist(), "xyz": t[:3, 3].tolist(),
            "quat_xyzw": quat_from_rotation(t[:3, :3]).tolist()}


def model_to_dict(stored: StoredModel) -> dict:
    model, layout, robot = stored.model, stored.model.layout, stored.model.robot
    coeffs = {
        robot.joint_names[j]: {c: model.joint_error_coefficients[j, m].tolist()
                               for m, c in enumerate(ERROR_COMPONENTS)}
        for j in range(robot.n_joints)}
    sigma = np.sqrt(np.clip(np.diag(stored.covariance), 0.0, None))
    return {
        "format": FORMAT, "version": VERSION,
        "units": "SI: m, rad; twists and covariances ordered x y z rx ry rz",
        "robot": robot_to_dict(robot),
        "measurement": stored.kind,
        "chebyshev": {"order": layout.order,
                      "joint_range": np.stack([layout.joint_lower, layout.joint_upper],
                                              1).tolist(),
                      "basis": "xi_j(q) = sum_k c_jk T_k(u), u = (q - mid) / half over "
                               "joint_range; outside it u is held at -1 or 1 (each "
                               "function at its edge value): extrapolation"},
        "joint_error_coefficients": coeffs,
        "camera_from_base": _transform(model.camera_from_base),
        "flange_from_target": _transform(model.flange_from_target),
        "parameters": {"names": layout.names(), "units": layout.units(),
                       "sigma": sigma.tolist()},
        "covariance": stored.covariance.tolist(),
        **({"systematic_covariance": stored.systematic_covariance.tolist()}
           if stored.systematic_covariance is not None else {}),
        "fit": stored.fit,
        **({"joint_compliance": {
            "rad_per_Nm": model.joint_compliance.tolist(),
            "model": "link angle = reading + rad_per_Nm x gravity torque (pinocchio RNEA on the "
                     "URDF of `robot-phm urdf`); every joint function is of the link angle"}}
           if layout.compliance else {}),
    }


def robot_to_dict(robot: RobotModel) -> dict:
    """Return the kinematic chain a model is fitted on, as model.json stores it."""
    out = {"name": robot.name, "source": robot.source or robot.name,
           "joint_names": list(robot.joint_names),
           "chain": {"origins": np.asarray(robot.origins).tolist(),
                     "digest": robot.chain_digest, "base_link": robot.base_link,
                     "tip_link": robot.tip_link,
                     "lower": robot.lower.tolist(), "upper": robot.upper.tolist(),
                     "max_speed": robot.max_speed.tolist(),
                     "link_masses": list(robot.link_masses)},
           "convention": "base_from_flange = origins_0 prod_j [Rz(q_j) origins_j E_j(q_j)]; E_j "
                         "after joint j's transform, in the frame whose z is joint j+1's axis"}
    if robot.d is not None:
        out["dh"] = {"d": robot.d.tolist(), "a": robot.a.tolist(), "alpha": robot.alpha.tolist(),
                     "convention": "origins_0 = I, origins_j = Tz(d_j) Tx(a_j) Rx(alpha_j)"}
    return out


def robot_from_dict(data: dict) -> RobotModel:
    """Return the chain a model.json was fitted on: a UR shorthand's, or a URDF's (from the file
    when it is still there and the same chain, for its geometry and masses; else as stored, so
    that a model stays readable after its URDF changed: a model belongs to the chain it was
    fitted on, and comparisons by chain digest refuse it for the new one). Raises when the stored
    chain does not give its own digest."""
    chain = data.get("chain")
    source = data.get("source", data["name"])
    if chain is None:                           # written before chains were stored: a UR name
        return load_robot(data["name"])
    origins = np.asarray(chain["origins"], dtype=float)
    if origins.ndim != 3 or origins.shape[1:] != (4, 4) or not np.all(np.isfinite(origins)):
        raise ValueError("robot.chain.origins: not a list of finite 4 x 4 transforms")
    stored = RobotModel(name=data["name"], origins=origins,
                        joint_names=tuple(data["joint_names"]),
                        lower=np.asarray(chain["lower"], float),
                        upper=np.asarray(chain["upper"], float),
                        max_speed=np.asarray(chain["max_speed"], float), link_radius=0.05,
                        link_masses=tuple(chain["link_masses"]), source=source,
                        base_link=chain["base_link"], tip_link=chain["tip_link"])
    if stored.chain_digest != chain["digest"]:
        raise ValueError("robot.chain: its origins and joint names do not give its digest "
                         f"{chain['digest']} (edited?)")
    try:
        current = load_robot(source)
    except ValueError:
        if not is_urdf_spec(source):
            raise
        return stored                           # the URDF is elsewhere now: the stored chain
    return current if current.chain_digest == stored.chain_digest else stored


def save_model(path, stored: StoredModel) -> Path:
    return write_json_atomic(path, model_to_dict(stored))


def load_model(path) -> StoredModel:
    """Read model.json; a clear error names the file and what is wrong."""
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ValueError(f"{path}: no such model file") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not JSON ({exc})") from None
    return model_from_dict(data, str(path))


def active_document(model: dict, decision: dict, checks: dict | None = None) -> dict:
    """Return model.json content as /phm/model carries it: marked as its robot's active
    model, with the decision that made it so (who, when, accept or rollback) and its checks."""
    return {**model, "acceptance": {
        "state": "active", "assessment_id": int(decision["assessment_id"]),
        "action": decision["action"], "decided_by": decision["decided_by"],
        "time": float(decision["time"]), "reason": decision.get("reason", ""),
        "checks_passed": None if checks is None else bool(checks.get("passed"))}}


def model_of_robot(text: str, robot: RobotModel, where: str) -> JointErrorModel:
    """Return the model in a model.json text (a message's) if it is of `robot`'s chain and its
    robot's active model (`active_document`); a ValueError names what is wrong (not JSON,
    malformed, another robot's, a candidate nobody accepted)."""
    try:
        data = json.loads(text)
    except ValueError as exc:
        raise ValueError(f"{where}: not JSON ({exc})") from None
    model = model_from_dict(data, where).model
    if model.robot.name != robot.name:
        raise ValueError(f"{where}: a model of a {model.robot.name}, this arm is a {robot.name}")
    if model.robot.chain_digest != robot.chain_digest:
        raise ValueError(f"{where}: a model of another {robot.name} chain (digest "
                         f"{model.robot.chain_digest}, this arm's {robot.chain_digest})")
    if (data.get("acceptance") or {}).get("state") != "active":
        raise ValueError(f"{where}: not an accepted, active model (a candidate moves nothing "
                         "until accepted: robot-phm model accept)")
    return model


def model_from_dict(data, where: str = "model") -> StoredModel:
    """Return the StoredModel of model.json content; errors name `where` (a file, a row)."""
    path = where
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise ValueError(f"{path}: not a robot_phm model file (format {FORMAT!r} expected)")
    if data.get("version") != VERSION:
        raise ValueError(f"{path}: model file version {data.get('version')} is not supported "
                         f"(this robot_phm reads version {VERSION})")
    try:
        robot = robot_from_dict(data["robot"])
        rng = np.asarray(data["chebyshev"]["joint_range"], dtype=float)
        compliance = data.get("joint_compliance")
        layout = ParameterLayout.from_range(int(data["chebyshev"]["order"]), rng[:, 0], rng[:, 1],
                                            compliance is not None)
        coeffs = np.array([[data["joint_error_coefficients"][name][c] for c in ERROR_COMPONENTS]
                           for name in data["robot"]["joint_names"]], dtype=float)
        model = JointErrorModel(robot, layout, coeffs,
                                np.asarray(data["camera_from_base"]["matrix"], dtype=float),
                                np.asarray(data["flange_from_target"]["matrix"], dtype=float),
                                None if compliance is None else np.asarray(
                                    compliance["rad_per_Nm"], dtype=float))
        if not np.all(np.isfinite(model.joint_compliance)):
            raise ValueError("joint_compliance.rad_per_Nm: not finite numbers")
        cov = np.asarray(data["covariance"], dtype=float)
        if cov.shape != (layout.n_parameters, layout.n_parameters):
            raise ValueError(f"covariance must be {layout.n_parameters} x {layout.n_parameters}")
        _check_numbers(coeffs, cov, data, layout)
        systematic = data.get("systematic_covariance")
        if systematic is not None:
            systematic = np.asarray(systematic, dtype=float)
            if systematic.shape != cov.shape:
                raise ValueError(f"systematic_covariance must be {layout.n_parameters} x "
                                 f"{layout.n_parameters}")
            _check_covariance(systematic, layout.names(), "systematic_covariance")
        return StoredModel(model, data["measurement"], cov, data.get("fit", {}), systematic)
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"{path}: malformed model file: {exc}") from None


def _check_numbers(coeffs, cov, data, layout) -> None:
    """Raise naming the key of the first number that cannot be a model's."""
    bad = np.argwhere(~np.isfinite(coeffs))
    if bad.size:
        j, c = bad[0][:2]
        name = data["robot"]["joint_names"][j]
        raise ValueError(f"joint_error_coefficients.{name}.{ERROR_COMPONENTS[c]}: "
                         f"{coeffs[tuple(bad[0])]} is not a finite number")
    for key in ("camera_from_base", "flange_from_target"):
        matrix = np.asarray(data[key]["matrix"], dtype=float)
        if matrix.shape != (4, 4) or not np.all(np.isfinite(matrix)):
            raise ValueError(f"{key}.matrix: not a finite 4 x 4 transform")
    _check_covariance(cov, layout.names(), "covariance")


def _check_covariance(cov, names, key: str) -> None:
    bad = np.argwhere(~np.isfinite(cov))
    if bad.size:
        i, k = bad[0]
        raise ValueError(f"{key}[{i}][{k}] ({names[i]}, {names[k]}): {cov[i, k]} is not a "
                         "finite number")
    if not np.allclose(cov, cov.T, rtol=1e-6, atol=1e-18):
        raise ValueError(f"{key}: not symmetric")
    negative = np.nonzero(np.diag(cov) < 0)[0]
    if negative.size:
        raise ValueError(f"{key}[{negative[0]}][{negative[0]}] ({names[negative[0]]}): "
                         f"variance {cov[negative[0], negative[0]]:g} is negative")
    smallest = np.linalg.eigvalsh(cov).min() if cov.size else 0.0
    if smallest < -1e-9 * max(np.abs(np.diag(cov)).max(initial=0.0), 1e-300):
        raise ValueError(f"{key}: not positive semi-definite (eigenvalue {smallest:g})")
