"""A check loop: a few of a full loop's poses, chosen for the power to find a change of any single
cause within a budget of robot time, visited in a verified tour ordered for time.

Robot time, as the executor spends it (planning/executor.py): per pose the move that reaches it
(a synchronised joint move at the loop's speed and acceleration limits, Motion.joint_move_time),
the settle time, the dwell (the camera's static window) and an arrival allowance (ARRIVAL_S). The tour is closed: the first pose
is reached from the last, as when checks repeat, so every second from the first command to the
last frame is counted whatever the arm did before (at most the move from elsewhere differs).
The tour starts where a clear joint move enters it from the full loop's last pose (where the arm
stands after a full loop) and its end leaves by one to the full loop's first (where a full loop
after a check starts); from anywhere else the first move is the cell's to make safe, as for any
loop.

The poses come from the full loop: the accepted model was fitted there, so its predictions and
their covariance hold (nothing is extrapolated), and each pose is already clear and visible. The
moves between them are new and checked for collisions here. The joints are kept literally (the
error model is a function of the joint angles, so another representation is another pose).

Power (assessment.check): a cause c of size s (mean TCP change over the volume) gives the
single-cause test a noncentrality s^2 |g_c|^2 / t_c^2, g_c its whitened direction with the rig
fitted out and t_c its TCP change per unit coefficient. The selection is greedy: the pose that
most raises the worst cause's |g_c| / t_c (then the sum of their logs, while some are unseen)
and still fits the budget; then single swaps while they raise the worst cause. The selection
weighs the readings' noise only; the sizes it reports (assessment.check.detectable_changes)
also count the accepted model's own uncertainty, as the check's statistic does.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np

from ..assessment.change import (DEFAULT_ALPHA, Fit, component_hypotheses, orthonormal,
                                 rig_indices)
from ..assessment.check import detectable_changes, positional, reading_covariance, tcp_per_unit
from ..estimation.measurements import Measurements
from ..estimation.solver import cramer_rao_covariance, whitened_jacobian_blocks
from ..kinematics import forward
from ..model import layout_from_data
from ..model.gauge import gauge_indices
from .cell import Cell
from .collision import CollisionWorld
from .design import PlanSettings
from .executor import ExecutionLimits
from .loop_file import Loop, LoopPose
from .scoring import nominal_model
from .segments import Motion, check_joint_move

# The noise per pose a check loop is planned for, by default the simulated chain's as measured
# (a static window's mean at 6-10 frames: the sample run's windows' median sigmas times its
# fit's factors, `robot-phm bench detection --noise chain`, docs/benchmarks.md); a cell's own
# goes in with --sigmas. Only the detectable sizes scale with it: the choice of poses depends on
# the ratios.
CHECK_SIGMAS = (4.9e-6, 0.75e-6, np.radians(2.32 / 3600))     # joint rad, position m, rotation rad
# What the executor spends per pose beyond the move, settling and dwell: arriving within its
# tolerance, the window's last frames (measured in the simulated cell: an 11-pose check planned
# at 60.25 s ran 60.8 s, 0.05 s a pose; twice that is allowed).
ARRIVAL_S = 0.1


def tour(cost: np.ndarray) -> tuple[list[int], float]:
    """Return (order, seconds) of a closed tour over all points with move times (n, n), infinite
    where no move is allowed: nearest neighbour from every start, each improved by 2-opt."""
    n = len(cost)
    if n <= 2:
        order = list(range(n))
        return order, float(sum(cost[order[k - 1], order[k]] for k in range(n)) if n > 1 else 0)

    def length(o):
        return float(sum(cost[o[k - 1], o[k]] for k in range(n)))

    best, best_len = None, np.inf
    for start in range(n):
        order, left = [start], set(range(n)) - {start}
        while left:
            nxt = min(left, key=lambda j: cost[order[-1], j])
            order.append(nxt)
            left.remove(nxt)
        improved = True
        while improved:
            improved = False
            for a in range(n - 1):
                for b in range(a + 2, n if a else n - 1):
                    i, j, k, m = order[a], order[a + 1], order[b], order[(b + 1) % n]
                    # joint moves take as long either way: the reversed stretch costs the same
                    if cost[i, k] + cost[j, m] < cost[i, j] + cost[k, m] - 1e-9:
                        order[a + 1:b + 1] = order[a + 1:b + 1][::-1]
                        improved = True
        total = length(order)
        if total < best_len:
            best, best_len = order, total
    return best, best_len


@dataclass
class CheckPlan:
    loop: Loop
    detectable: dict              # assessment.check.detectable_changes at the chosen poses
    robot_time_s: float
    candidates: int
    seconds: float                # planning time


class _Scorer:
    """Per candidate pose its whitened rows (6, P) of every single cause and of the rig."""

    def __init__(self, model, meas: Measurements, hyps, t_unit: np.ndarray):
        rows = whitened_jacobian_blocks(model, meas, np.arange(model.layout.n_parameters))
        self.causes = rows[:, :, [h.indices[0] for h in hyps]] / t_unit   # per m of TCP change
        self.rig = rows[:, :, rig_indices(model.layout)]

    def score(self, chosen: list[int]) -> tuple[float, float]:
        """Return (the worst cause's |g_c| / t_c, the sum of log(...) with unseen ones floored),
        the rig fitted out (from 3 poses on; before, the first poses are chosen without it)."""
        g = self.causes[chosen].reshape(-1, self.causes.shape[2])
        if len(chosen) >= 3:
            u = orthonormal(self.rig[chosen].reshape(-1, self.rig.shape[2]))
            g = g - u @ (u.T @ g)
        norms = np.linalg.norm(g, axis=0)
        return float(norms.min()), float(np.sum(np.log(np.maximum(norms, 1e-9 * norms.max()))))


def loop_motion(loop: Loop, cell: Cell, speed_fraction: float | None = None) -> Motion:
    """Return the motion limits a loop was planned with (its settings' speed fraction and joint
    acceleration, the planner's defaults where it names none), or at speed_fraction."""
    base = PlanSettings()
    return replace(base, speed_fraction=float(speed_fraction or loop.settings.get(
        "speed_fraction", base.speed_fraction)), joint_acceleration=float(loop.settings.get(
            "joint_acceleration", base.joint_acceleration))).motion(cell)


def seconds(moves: np.ndarray, stop: np.ndarray, chosen: list[int]) -> float:
    """Return the robot time of a closed tour through the chosen poses (moves, settle, dwell)."""
    _, moving = tour(moves[np.ix_(chosen, chosen)])
    return moving + float(stop[chosen].sum())


def _inserted(moves, stop, order: list[int], moving: float, c: int) -> float:
    """Return the robot time with pose c inserted where it costs least in the closed tour."""
    if not order:
        return float(stop[c])
    extra = min(moves[order[k - 1], c] + moves[c, order[k]] - moves[order[k - 1], order[k]]
                for k in range(len(order)))
    return moving + extra + float(stop[order].sum() + stop[c])


def _choose(scorer: _Scorer, moves, stop, budget_s: float, chosen: list[int],
            banned: set[int]) -> list[int]:
    """Return poses added to `chosen` greedily (the best score that still fits the budget),
    then improved by single swaps while they raise the worst cause and fit."""
    chosen = list(chosen)
    candidates = [c for c in range(len(moves)) if c not in banned]
    sub, moving = tour(moves[np.ix_(chosen, chosen)]) if chosen else ([], 0.0)
    order = [chosen[k] for k in sub]
    while True:
        best, best_key = None, None
        for c in candidates:
            if c in chosen or _inserted(moves, stop, order, moving, c) > budget_s:
                continue
            key = scorer.score(chosen + [c])
            if best_key is None or key > best_key:
                best, best_key = c, key
        if best is None:
            break
        chosen.append(best)
        sub, moving = tour(moves[np.ix_(chosen, chosen)])
        order = [chosen[k] for k in sub]
    if len(chosen) < 3:
        return chosen
    current = scorer.score(chosen)
    improved = True
    while improved:
        improved = False
        for k in range(len(chosen)):
            for c in candidates:
                if c in chosen:
                    continue
                trial = chosen[:k] + [c] + chosen[k + 1:]
                key = scorer.score(trial)
                if key > current and seconds(moves, stop, trial) <= budget_s:
                    chosen, current, improved = trial, key, True
    return chosen


def _entry(world: CollisionWorld, motion: Motion, q_all: np.ndarray, visit: list[int]) -> dict:
    """Return where the closed tour starts. After a full loop the arm stands at its last pose, and
    a full loop after a check starts at its first: the start entered from the former by a clear
    joint move, whose previous pose leaves to the latter by one, the shortest such (then one
    with a clear entry only; then the tour as it is, said)."""
    last, first = q_all[-1], q_all[0]
    options = []
    for k, i in enumerate(visit):
        into = i == len(q_all) - 1 or check_joint_move(world, last, q_all[i])[0] is not None
        out = visit[k - 1] == 0 or check_joint_move(world, q_all[visit[k - 1]], first)[0] \
            is not None
        if into:
            options.append((not out, motion.joint_move_time(last, q_all[i]), k, out))
    if not options:
        return {"index": 0, "entered_from": None, "leaves_to": None,
                "message": "no pose of the check can be reached from the full loop's last by a "
                           "clear joint move: bring the arm to its first pose yourself"}
    _, _, k, out = min(options)
    return {"index": k, "entered_from": "the full loop's last pose",
            "leaves_to": "the full loop's first pose" if out else None,
            "message": "entered from the full loop's last pose"
                       + (", left towards its first" if out else
                          "; no clear move from its end to the full loop's first pose")}


def _verified_tour(world: CollisionWorld, scorer: _Scorer, motion: Motion, moves, stop,
                   budget_s: float, q_all: np.ndarray, clear: dict) -> tuple[list[int], dict]:
    """Return (the poses in visiting order, the entry: _entry) of the best set whose closed tour
    fits budget_s, every move of the tour checked for collisions (once: `clear` remembers; a
    move that collides is never taken again: moves set to infinity)."""
    banned: set[int] = set()
    chosen = _choose(scorer, moves, stop, budget_s, [], banned)
    while True:
        if len(chosen) < 3:
            raise ValueError(f"no 3 of the loop's poses fit a budget of {budget_s:g} s")
        order, moving = tour(moves[np.ix_(chosen, chosen)])
        visit = [chosen[k] for k in order]
        if np.isfinite(moving):
            blocked = 0
            for k in range(len(visit)):
                a, b = sorted((visit[k - 1], visit[k]))
                if (a, b) not in clear:
                    clear[a, b] = check_joint_move(world, q_all[a], q_all[b])[0] is not None
                if not clear[a, b]:
                    moves[a, b] = moves[b, a] = np.inf
                    blocked += 1
            if not blocked:
                entry = _entry(world, motion, q_all, visit)
                return visit[entry["index"]:] + visit[:entry["index"]], entry
            if seconds(moves, stop, chosen) <= budget_s:
                continue                     # the same poses, another tour
        # No tour through these poses fits: the one with the fewest clear moves goes.
        worst = min(chosen, key=lambda c: np.isfinite(moves[c, chosen]).sum())
        banned.add(worst)
        chosen = _choose(scorer, moves, stop, budget_s, [c for c in chosen if c != worst],
                         banned)


def plan_check(cell: Cell, full: Loop, budget_s: float, motion: Motion, q_eval: np.ndarray, *,
               limits: ExecutionLimits | None = None, dwell: float | None = None,
               sigmas: tuple[float, float, float] = CHECK_SIGMAS, alpha: float = DEFAULT_ALPHA,
               log=None) -> CheckPlan:
    """Return a verified check loop of the full loop's poses whose robot time (closed tour, see
    the module docstring) fits budget_s and whose worst single cause is found at the smallest
    size; q_eval: the joints over which causes are sized (the assessment's volume)."""
    started = time.perf_counter()
    say = log or (lambda _msg: None)
    limits = limits or ExecutionLimits()
    robot = cell.robot
    q_all = full.joints
    dwells = np.array([p.dwell if dwell is None else dwell for p in full.poses])
    stop = dwells + limits.settle_time
    if budget_s < 3 * stop.min():
        raise ValueError(f"a check loop needs at least 3 poses: {3 * stop.min():.1f} s of "
                         f"settling and dwell alone, the budget is {budget_s:g} s")
    layout = layout_from_data(q_all, int(full.settings.get("order", 2)))
    model = nominal_model(cell, layout)
    meas = Measurements.isotropic(q_all, model.camera_from_target(q_all), sigma_joint=sigmas[0],
                                  sigma_position=sigmas[1], sigma_rotation=sigmas[2])
    per_pose = reading_covariance(model, meas)
    # The accepted model as the full loop determines it (one loop; a pooled baseline is better).
    free = np.setdiff1d(np.arange(layout.n_parameters), gauge_indices(robot, layout))
    covariance = np.zeros((layout.n_parameters,) * 2)
    covariance[np.ix_(free, free)] = cramer_rao_covariance(model, meas, free)
    accepted = Fit(model, covariance)
    hyps = [h for j in range(1, layout.n_joints + 1) for h in component_hypotheses(layout, j)]
    t_unit = tcp_per_unit(model, hyps, q_eval)
    hyps = [h for h, moving in zip(hyps, positional(t_unit)) if moving]
    t_unit = t_unit[positional(t_unit)]
    scorer = _Scorer(model, meas, hyps, t_unit)
    # Joint moves between the loop's poses are new: each move a tour takes is checked for
    # collisions (once), and one that collides is never taken again (a pose close to an
    # obstacle, reached by a straight line in the full loop, may leave no joint move at all).
    moves = np.array([[motion.joint_move_time(a, b) for b in q_all] for a in q_all])
    clear: dict[tuple[int, int], bool] = {}
    with CollisionWorld(cell) as world:
        target = budget_s
        for _ in range(6):
            visit, entry = _verified_tour(world, scorer, motion, moves, stop, target, q_all,
                                          clear)
            # Counted as the executor spends it: the move in (from the full loop's last pose,
            # or the tour's own closing move when checks repeat: the longer), the moves, the
            # stops and the arrival allowance per pose.
            inward = max(moves[visit[-1], visit[0]],
                         motion.joint_move_time(q_all[-1], q_all[visit[0]]))
            robot_time = float(sum(moves[visit[k - 1], visit[k]] for k in range(1, len(visit)))
                               + inward + stop[visit].sum() + ARRIVAL_S * len(visit))
            if robot_time <= budget_s:
                break
            target -= robot_time - budget_s + 0.05
        else:
            raise ValueError(f"no check loop's robot time fits a budget of {budget_s:g} s")
    say(f"{len(visit)} of the loop's {len(q_all)} poses chosen; {len(clear)} joint moves "
        f"checked for collisions, {sum(not v for v in clear.values())} collide; "
        f"{entry['message']}")
    poses = []
    for k, i in enumerate(visit):
        src = full.poses[i]
        move = moves[visit[k - 1], i]
        poses.append(LoopPose(f"c{k:02d}_{src.name}", q_all[i].copy(),
                              forward(robot, q_all[i]), "joint", float(dwells[i]), float(move)))
    found = detectable_changes(accepted, q_all[visit], per_pose[visit], q_eval, alpha=alpha)
    settings = {"kind": "check", "budget_s": float(budget_s),
                "from_loop": str(full.source) if full.source else None,
                "order": int(full.settings.get("order", 2)),
                "speed_fraction": full.settings.get("speed_fraction"),
                "joint_acceleration": float(motion.joint_acceleration),
                "settle_time": float(limits.settle_time),
                "entered_from": entry["entered_from"], "leaves_to": entry["leaves_to"],
                "sigmas": {"joint_rad": float(sigmas[0]), "position_m": float(sigmas[1]),
                           "rotation_rad": float(sigmas[2])}}
    scores = {"poses": len(poses), "run_time_s": robot_time, "closed_tour": True,
              "detectable_95_tcp_m": {"worst": found["worst_tcp_m"],
                                      "worst_cause": f"joint {found['causes'][0]['joint']} "
                                                     f"{found['causes'][0]['component']}",
                                      "median": float(np.median([c["tcp_m"] for c in
                                                                 found["causes"]]))}}
    loop = Loop(robot=full.robot, joint_names=list(full.joint_names), poses=poses,
                cell=full.cell if full.source is None else str(full.cell_path().resolve()),
                settings=settings, scores=scores, verified=True)
    return CheckPlan(loop, found, robot_time, len(q_all), time.perf_counter() - started)
