"""The chain's noise: the sample run's windows as the estimator formed them, the factors its fit
estimated, the sim truth at its time; and readings drawn with that noise (the benches that fit
synthetic loops at the sample run's poses share them)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..estimation import Measurements
from ..io.config_file import config_path, sample_bag
from ..kinematics import load_robot
from ..kinematics.se3 import so3_exp
from ..model import JointErrorModel
from ..monitoring.replay import replay_bag
from ..planning.cell import default_cell_path, load_cell
from ..sim.truth import load_sim_truth


@dataclass(frozen=True)
class Chain:
    """The chain's noise at the sample run's poses, and the truth it measured."""

    truth: JointErrorModel
    joints: np.ndarray                 # (N, 6) where the arm stood
    joint_covariance: np.ndarray       # (N, 6, 6) as the windows state it
    camera_covariance: np.ndarray      # (N, 6, 6)
    factors: dict[str, float]          # what the sample run's fit estimated per group

    def sigmas(self) -> tuple[float, float]:
        """Return the median per-pose position (m) and rotation (rad) sigma, per axis."""
        d = np.sqrt(np.diagonal(self.camera_covariance, axis1=1, axis2=2))
        return float(np.median(d[:, :3])), float(np.median(d[:, 3:]))


def chain_noise(bag=None) -> Chain:
    """Return the windows' covariances of a recorded run (default the sample bag), the factors
    its fit estimated, and the sim truth at its time."""
    found: dict = {}
    records, _ = replay_bag(bag or sample_bag(), load_robot("ur3"), robot_id="ur3-sim",
                            measurements=found)
    record = records[0]
    meas = found[record["loop_id"]]
    sim = load_sim_truth(config_path("sim_truth.yaml"), load_cell(default_cell_path()))
    truth = sim.model(load_robot("ur3"), float(record["stamp"]))
    factors = {g: float(v["factor"]) for g, v in record["fit"]["variance_factors"].items()}
    return Chain(truth, meas.joints, meas.joint_covariance, meas.measurement_covariance,
                 factors)


def draw(chain: Chain, truth: JointErrorModel, factors: dict, seed: int) -> Measurements:
    """Return readings of `truth` at the chain's poses with its noise times `factors`."""
    rng = np.random.default_rng(seed)
    n = len(chain.joints)
    scale = np.array([factors.get("positions", 1.0)] * 3 + [factors.get("rotations", 1.0)] * 3)
    joint_noise = np.linalg.cholesky(chain.joint_covariance) @ rng.standard_normal((n, 6, 1))
    camera_noise = (np.linalg.cholesky(chain.camera_covariance)
                    @ rng.standard_normal((n, 6, 1)))[..., 0] * scale
    poses = truth.camera_from_target(chain.joints)
    poses[:, :3, 3] += camera_noise[:, :3]
    poses[:, :3, :3] = so3_exp(camera_noise[:, 3:]) @ poses[:, :3, :3]
    readings = chain.joints + factors.get("joints", 1.0) * joint_noise[..., 0]
    return Measurements(readings, poses, chain.joint_covariance, chain.camera_covariance)
