"""Design a fixed loop: candidate poses, feasible branches, greedy selection, verified tour.

METHOD.md section 5. Steps: a grid of target positions in a shell around the shoulder (minus a
dead zone around the base axis, above the table) times a set of orientations relative to the
target facing the rig; poses the rig cannot see are dropped; analytic IK gives up to 8 branches,
kept if inside the limits, away from singularities, collision-free and unoccluded; a greedy
selection adds the branch configuration that most raises the log-determinant of the
identification information, plus a bonus for empty joint-angle bins and empty workspace cells;
the selected poses are then visited nearest-first, each reached by a verified straight line if
possible, else by a verified joint move, else through another branch, else skipped with a reason.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.spatial.transform import Rotation

from ..io.config_file import ConfigError, Section
from ..kinematics import inverse_many
from ..model import ParameterLayout
from .cell import Cell
from .collision import CollisionWorld
from .loop_file import Loop, LoopPose
from .scoring import joint_bins, loop_scores, pose_information
from .segments import Motion, Singularity, check_joint_move, check_linear

DEFAULT_ORIENTATIONS = tuple((tx, ty, spin) for tx, ty in ((0, 0), (30, 0), (-30, 0), (0, 30),
                                                            (0, -30))
                             for spin in (-135, -45, 45, 135))


@dataclass(frozen=True)
class PlanSettings:
    """What the planner is asked for. Lengths in m, angles in degrees where named *_deg.

    orientations: (tilt about the facing frame's x, tilt about its y, spin about the normal), deg,
    relative to the target facing the middle of the rig.
    """

    grid_spacing: float = 0.08
    shell_inner: float = 0.15          # target centre distance from the shoulder joint
    shell_outer: float = 0.55
    dead_zone_radius: float = 0.12     # around the base axis
    min_height: float = 0.10           # target centre above the table top
    orientations: tuple[tuple[float, float, float], ...] = DEFAULT_ORIENTATIONS
    n_poses: int = 64
    spare_poses: int = 32              # selected beyond n_poses to replace skipped ones
    order: int = 2
    speed_fraction: float = 0.5
    joint_acceleration: float = 1.4    # rad/s^2
    linear_speed: float = 0.25         # m/s
    linear_acceleration: float = 1.2   # m/s^2
    dwell: float = 2.0                 # s at each pose: settling and the camera's static window
    evenness_weight: float = 1.0
    singularity: Singularity = field(default_factory=Singularity)

    def validate(self, cell: Cell) -> None:
        """Raise ConfigError naming the first setting that cannot work in this cell."""
        if not self.orientations:
            raise ConfigError("plan settings: orientations is empty; give at least one "
                              "(tilt_x_deg, tilt_y_deg, spin_deg)")
        if self.grid_spacing <= 0:
            raise ConfigError(f"plan settings: grid_spacing must be positive, got {self.grid_spacing}")
        if not 0 <= self.shell_inner < self.shell_outer:
            raise ConfigError(f"plan settings: need 0 <= shell_inner < shell_outer, got "
                              f"{self.shell_inner} and {self.shell_outer} m")
        reach = approximate_reach(cell)
        if self.shell_inner >= reach:
            raise ConfigError(f"plan settings: shell_inner {self.shell_inner:g} m is beyond the "
                              f"{cell.robot.name}'s reach (~{reach:.2f} m from the shoulder)")
        if cell.table_height + self.min_height >= cell.robot.shoulder()[2] + self.shell_outer:
            raise ConfigError(f"plan settings: nothing of the shell lies {self.min_height:g} m "
                              f"above the table")
        if self.n_poses < 1 or self.order < 0:
            raise ConfigError("plan settings: n_poses must be >= 1 and order >= 0")
        if not 0 < self.speed_fraction <= 1:
            raise ConfigError(f"plan settings: speed_fraction must be in (0, 1], got "
                              f"{self.speed_fraction}")

    def motion(self, cell: Cell) -> Motion:
        return Motion(cell.robot.max_speed * self.speed_fraction, self.joint_acceleration,
                      self.linear_speed, self.linear_acceleration)

    def to_dict(self) -> dict:
        return {"grid_spacing": self.grid_spacing, "shell_inner": self.shell_inner,
                "shell_outer": self.shell_outer, "dead_zone_radius": self.dead_zone_radius,
                "min_height": self.min_height,
                "orientations": [list(map(float, o)) for o in self.orientations],
                "n_poses": self.n_poses, "order": self.order,
                "speed_fraction": self.speed_fraction,
                "joint_acceleration": self.joint_acceleration, "linear_speed": self.linear_speed,
                "linear_acceleration": self.linear_acceleration, "dwell": self.dwell}


def settings_from_section(section: Section, base: PlanSettings | None = None) -> PlanSettings:
    """Return settings from a config mapping (keys as in PlanSettings.to_dict); others default."""
    base = base or PlanSettings()
    known = set(base.to_dict()) | {"evenness_weight", "spare_poses"}
    unknown = sorted(set(section.data) - known - {"format", "version"})
    if unknown:
        raise ConfigError(f"{section.where}: unknown plan setting(s) {', '.join(unknown)}")
    values = {}
    for key in known - {"orientations", "n_poses", "order", "spare_poses"}:
        if section.has(key):
            values[key] = section.number(key)
    for key in ("n_poses", "order", "spare_poses"):
        if section.has(key):
            values[key] = section.integer(key, minimum=0)
    if section.has("orientations"):
        raw = section.data["orientations"]
        arr = section.array("orientations") if raw else np.zeros((0, 3))
        if arr.size and (arr.ndim != 2 or arr.shape[1] != 3):
            raise ConfigError(f"{section.where}.orientations: expected a list of "
                              "[tilt_x_deg, tilt_y_deg, spin_deg]")
        values["orientations"] = tuple(tuple(float(v) for v in row) for row in arr)
    return replace(base, **values)


def approximate_reach(cell: Cell) -> float:
    """Return an upper bound (m) of the target centre's distance from the shoulder joint."""
    robot = cell.robot
    if not robot.is_ur:
        return robot.reach() + float(np.linalg.norm(cell.target.centre_in_flange))
    return float(abs(robot.a[1]) + abs(robot.a[2]) + np.hypot(robot.d[3], robot.d[4])
                 + robot.d[5] + np.linalg.norm(cell.target.centre_in_flange))


def candidate_positions(cell: Cell, settings: PlanSettings) -> np.ndarray:
    """Return grid positions (M, 3) m of the target centre inside the shell, above the table."""
    shoulder = cell.robot.shoulder()
    half = np.arange(0.0, settings.shell_outer + 1e-9, settings.grid_spacing)
    axis = np.concatenate([-half[:0:-1], half])
    grid = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), axis=-1).reshape(-1, 3) + shoulder
    radius = np.linalg.norm(grid - shoulder, axis=1)
    keep = ((radius >= settings.shell_inner) & (radius <= settings.shell_outer)
            & (np.hypot(grid[:, 0], grid[:, 1]) >= settings.dead_zone_radius)
            & (grid[:, 2] >= cell.table_height + settings.min_height))
    return grid[keep]


def facing_rotations(cell: Cell, positions: np.ndarray, settings: PlanSettings) -> np.ndarray:
    """Return base_from_flange rotations (M, O, 3, 3): the target faces the rig, then each offset.

    The printed face looks along the flange's z (target -z); facing means flange z points at the
    middle of the rig; the facing frame's x is horizontal.
    """
    rig_middle = cell.camera_centres().mean(axis=0)
    z = rig_middle - positions
    z /= np.linalg.norm(z, axis=1, keepdims=True)
    x = np.cross(np.array([0.0, 0.0, 1.0]), z)
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    y = np.cross(z, x)
    face_from_target_face = np.stack([x, y, z], axis=-1)                 # (M, 3, 3)
    offsets = np.array(settings.orientations, dtype=float)
    rel = Rotation.from_euler("XYZ", np.radians(offsets)).as_matrix()   # (O, 3, 3)
    # The flange's rotation: facing frame, then the offset; the target's own rotation in the
    # flange frame is undone so that the printed face (not the flange) is what faces the rig.
    r_ft = cell.target.flange_from_target[:3, :3]
    face_z_in_target = np.diag([1.0, -1.0, -1.0])      # printed face normal is target -z
    return face_from_target_face[:, None] @ rel[None] @ (r_ft @ face_z_in_target).T


def visible(cell: Cell, base_from_target: np.ndarray) -> np.ndarray:
    """Return (N,) bool: the board outline is inside both images, faces both cameras and its
    centre is within the cell's max_distance of each."""
    outline = cell.target.outline()
    pts = np.einsum("nij,kj->nki", base_from_target[:, :3, :3], outline) + base_from_target[:, None,
                                                                                            :3, 3]
    ok = np.ones(len(base_from_target), dtype=bool)
    normal = -base_from_target[:, :3, 2]                 # the printed face looks along target -z
    centre = base_from_target[:, :3, :3] @ cell.target.centre + base_from_target[:, :3, 3]
    eyes = cell.camera_centres()
    for camera, cam_from_left, eye in ((cell.rig.left, np.eye(4), eyes[0]),
                                       (cell.rig.right, cell.rig.right_from_left, eyes[1])):
        cam_from_base = cam_from_left @ cell.camera_from_base
        local = pts @ cam_from_base[:3, :3].T + cam_from_base[:3, 3]
        ok &= camera.in_view(local.reshape(-1, 3), cell.image_margin_px).reshape(-1, 4).all(axis=1)
        to_eye = eye - centre
        cos = np.einsum("ni,ni->n", normal, to_eye) / np.linalg.norm(to_eye, axis=1)
        ok &= cos >= np.cos(cell.max_view_angle)
        ok &= np.linalg.norm(to_eye, axis=1) <= cell.max_distance
    return ok


@dataclass
class Candidates:
    """Candidate configurations: joints (C, 6), pose id (C,), branch (C,), flange poses per pose.

    Visible, reachable, inside the limits and away from singularities; collisions and line of
    sight are checked on demand (`check`), since the selection looks at few of them.
    """

    joints: np.ndarray
    pose_id: np.ndarray
    branch: np.ndarray
    base_from_flange: np.ndarray       # (M, 4, 4) per pose id
    counts: dict
    world: CollisionWorld
    rejected: dict = field(default_factory=dict)
    _verdict: dict = field(default_factory=dict)

    def check(self, i: int) -> str | None:
        """Return None if candidate i is collision-free and the rig sees the board, else why."""
        if i not in self._verdict:
            cell = self.world.cell
            q = self.joints[i]
            why = self.world.collision(q) or self.world.occluded(
                q, cell.camera_centres(), np.vstack([cell.target.outline(), cell.target.centre]))
            self._verdict[i] = why
            if why:
                key = why.split(" within ")[0].split(" hits ")[0] if "sight" not in why else why
                self.rejected[key] = self.rejected.get(key, 0) + 1
        return self._verdict[i]

    @property
    def checked(self) -> int:
        """How many candidates were checked for collisions and line of sight."""
        return len(self._verdict)


def candidate_configurations(cell: Cell, settings: PlanSettings,
                             world: CollisionWorld) -> Candidates:
    """Return the candidate branch configurations of the grid poses, with counts per stage."""
    robot = cell.robot
    positions = candidate_positions(cell, settings)
    if len(positions) == 0:
        raise ConfigError("plan settings: no grid point lies in the shell, outside the dead zone "
                          "and above the table; widen shell_outer or lower min_height")
    rot = facing_rotations(cell, positions, settings).reshape(-1, 3, 3)
    flange = np.tile(np.eye(4), (len(rot), 1, 1))
    flange[:, :3, :3] = rot
    flange[:, :3, 3] = (np.repeat(positions, len(settings.orientations), axis=0)
                        - rot @ cell.target.centre_in_flange)
    seen = visible(cell, flange @ cell.target.flange_from_target)
    flange = flange[seen]
    counts = {"grid_positions": int(len(positions)), "poses": int(len(rot)),
              "visible_poses": int(seen.sum())}
    if not seen.any():
        raise ConfigError("the rig sees none of the candidate poses: check rig_pose, the shell "
                          "and the orientations")
    joints, valid = inverse_many(robot, flange)
    counts["reachable_branches"] = int(valid.sum())
    if not valid.any():
        raise ConfigError(f"none of the {len(flange)} visible poses is reachable by the "
                          f"{robot.name} (reach ~{approximate_reach(cell):.2f} m from the shoulder)")
    pose_id, branch = np.nonzero(valid)
    q = joints[pose_id, branch]
    keep = robot.within_limits(q, tolerance=1e-9)
    counts["within_limits"] = int(keep.sum())
    keep &= settings.singularity.clear(robot, q)
    counts["clear_of_singularities"] = int(keep.sum())
    if not keep.any():
        raise ConfigError("every reachable candidate is outside the joint limits or near a "
                          "singularity")
    return Candidates(q[keep], pose_id[keep], branch[keep], flange, counts, world)


def greedy_selection(info: np.ndarray, cand: Candidates, positions: np.ndarray, n: int,
                     settings: PlanSettings) -> list[int]:
    """Return up to n feasible candidate indices chosen greedily, best first.

    Each step takes the candidate with the largest D-optimal gain (log-determinant of the
    identification information) plus a bonus for empty 10-degree joint bins and empty workspace
    cells, checking collisions and line of sight only for the one it takes. info: whitened
    Jacobian blocks (C, 6, P), columns scaled to unit RMS over the candidates so that metres and
    radians weigh alike; the information starts from a weak prior (1e-3 per column) so that the
    first gains are finite. Sherman-Morrison-Woodbury keeps G_c = L_c M (M the inverse
    information) current at O(C 36 P) per step.
    """
    scale = np.sqrt(np.mean(info ** 2, axis=(0, 1)))
    lc = info / np.where(scale > 0, scale, 1.0)
    lc_t = np.swapaxes(lc, 1, 2)
    prior = 1e-3
    g = lc / prior                                            # L_c M with M = I / prior
    bins = joint_bins(cand.joints)
    bins -= bins.min(axis=0)
    bin_counts = np.zeros((bins.shape[1], bins.max() + 1))
    voxels = np.floor(positions / (2 * settings.grid_spacing)).astype(int)
    voxel_id = np.unique(voxels, axis=0, return_inverse=True)[1].reshape(-1)
    voxel_counts = np.zeros(voxel_id.max() + 1)
    chosen: list[int] = []
    available = np.ones(len(lc), dtype=bool)
    eye6 = np.eye(6)
    while len(chosen) < n and available.any():
        gain = np.linalg.slogdet(eye6 + g @ lc_t)[1]
        even = (1.0 / (1.0 + bin_counts[np.arange(bins.shape[1]), bins])).mean(axis=1)
        spread = 1.0 / (1.0 + voxel_counts[voxel_id])
        score = gain / max(gain[available].max(), 1e-12) + settings.evenness_weight * (
            0.7 * even + 0.3 * spread)
        score[~available] = -np.inf
        best = None
        for i in np.argsort(-score, kind="stable"):
            if not available[i]:
                break                      # the rest are taken or rejected (score -inf)
            available[i] = False
            if cand.check(int(i)) is None:
                best = int(i)
                break
        if best is None:
            break
        chosen.append(best)
        bin_counts[np.arange(bins.shape[1]), bins[best]] += 1
        voxel_counts[voxel_id[best]] += 1
        s = eye6 + g[best] @ lc_t[best]
        g = g - (g @ lc_t[best]) @ np.linalg.solve(s, g[best])
    return chosen


@dataclass
class PlanResult:
    loop: Loop
    counts: dict
    skipped: list[str]
    seconds: float


def plan_loop(cell: Cell, settings: PlanSettings | None = None, *, log=None) -> PlanResult:
    """Return a verified fixed loop for the cell; `log(str)` receives progress lines."""
    started = time.perf_counter()
    settings = settings or PlanSettings()
    settings.validate(cell)
    say = log or (lambda _msg: None)
    robot = cell.robot
    motion = settings.motion(cell)
    with CollisionWorld(cell) as world:
        cand = candidate_configurations(cell, settings, world)
        say(f"{cand.counts['clear_of_singularities']} candidate configurations of "
            f"{cand.counts['visible_poses']} visible poses")
        lo, hi = cand.joints.min(axis=0), cand.joints.max(axis=0)
        layout = ParameterLayout.from_range(settings.order, lo - 1e-3, hi + 1e-3)
        info = pose_information(cell, cand.joints, layout)
        centres = (cand.base_from_flange[cand.pose_id] @ cell.target.flange_from_target)[:, :3, 3]
        pool = greedy_selection(info, cand, centres, settings.n_poses + settings.spare_poses,
                                settings)
        poses, skipped = _tour(world, cand, pool, settings, motion)
        cand.counts["checked"] = cand.checked
        cand.counts["rejected"] = dict(sorted(cand.rejected.items(), key=lambda kv: -kv[1]))
    scores = loop_scores(cell, np.array([p.joints for p in poses]),
                         np.array([p.move_time for p in poses]), np.array([p.dwell for p in poses]),
                         [p.motion for p in poses], settings.order)
    loop = Loop(robot=robot.source or robot.name, joint_names=list(robot.joint_names), poses=poses,
                cell=str(cell.source) if cell.source else None, settings=settings.to_dict(),
                scores=scores, verified=True)
    return PlanResult(loop, cand.counts, skipped, time.perf_counter() - started)


def nearest_representation(q: np.ndarray, reference: np.ndarray, robot) -> np.ndarray:
    """Return q (6,) shifted by whole turns per joint to lie nearest reference, inside the limits.

    q and q + 2 pi k are the same physical configuration; moveJ takes the angles literally, so the
    nearest representation is the shortest move.
    """
    turns = np.round((reference - q) / (2 * np.pi))
    out = q + 2 * np.pi * turns
    for _ in range(2):
        out = np.where(out > robot.upper, out - 2 * np.pi, out)
        out = np.where(out < robot.lower, out + 2 * np.pi, out)
    return np.where(robot.within_limits(out[None], 1e-9)[0], out, q)


def _tour(world: CollisionWorld, cand: Candidates, pool: list[int], settings: PlanSettings,
          motion: Motion):
    """Visit the pool nearest-first with verified motions; return (poses, skipped reasons)."""
    robot = world.cell.robot
    queue = list(pool[:settings.n_poses])
    spares = list(pool[settings.n_poses:])
    poses: list[LoopPose] = []
    skipped: list[str] = []
    current = cand.joints[queue.pop(0)]
    first_id = int(cand.pose_id[pool[0]])
    poses.append(LoopPose("p000", current, cand.base_from_flange[first_id], "joint",
                          settings.dwell, 0.0))
    while queue:
        times = [motion.joint_move_time(current, cand.joints[c]) for c in queue]
        c = queue.pop(int(np.argmin(times)))
        pid = int(cand.pose_id[c])
        target = cand.base_from_flange[pid]
        reached, how, seconds, why = None, None, None, []
        path, info = check_linear(world, settings.singularity, current, target)
        if path is not None:
            reached, how, seconds = path[-1], "linear", motion.linear_move_time(path, info)
        else:
            why.append(info)
            # This branch first, then the pose's other feasible branches, nearest first.
            others = [a for a in np.nonzero(cand.pose_id == pid)[0]
                      if a != c and cand.check(int(a)) is None]
            order = [c] + sorted(others,
                                 key=lambda a: motion.joint_move_time(current, cand.joints[a]))
            for option in order:
                goal = nearest_representation(cand.joints[option], current, robot)
                path, reason = check_joint_move(world, current, goal)
                if path is not None:
                    reached, how = goal, "joint"
                    seconds = motion.joint_move_time(current, reached)
                    break
                why.append(reason)
        if reached is None:
            where = (target @ world.cell.target.flange_from_target)[:3, 3]
            skipped.append(f"pose at ({where[0]:.2f}, {where[1]:.2f}, {where[2]:.2f}) m: "
                           + "; ".join(dict.fromkeys(why)))
            if spares:
                queue.append(spares.pop(0))
            continue
        poses.append(LoopPose(f"p{len(poses):03d}", reached, target, how, settings.dwell, seconds))
        current = reached
    return poses, skipped
