"""The thermal model: what temperature does to the chain, its identification from loops at
different temperatures, and the change test like with like."""

import numpy as np
import pytest
from dataclasses import replace

from robot_phm.kinematics.robots import RobotModel
from robot_phm.model import JointErrorModel, ParameterLayout
from robot_phm.model.thermal import (ThermalSensitivity, link_temperatures, thermal_increment,
                                     thermal_jacobian)


def _grown(robot: RobotModel, expansion, zero, change) -> RobotModel:
    """The arm with each link's translation scaled and each joint's zero turned, exactly."""
    origins = robot.origins.copy()
    links = link_temperatures(change)
    for j in range(robot.n_joints):
        turn = np.eye(4)
        c, s = np.cos(zero[j] * change[j]), np.sin(zero[j] * change[j])
        turn[:2, :2] = [[c, -s], [s, c]]
        grown = origins[j + 1].copy()
        grown[:3, 3] *= 1 + expansion[j] * links[j]
        origins[j + 1] = turn @ grown
    return replace(robot, origins=origins)


@pytest.mark.parametrize("arm", ["ur3", "iiwa"])
def test_thermal_increment_is_the_grown_arm(arm, ur3, iiwa, rng):
    robot = ur3 if arm == "ur3" else iiwa
    n = robot.n_joints
    layout = ParameterLayout.from_range(2, robot.lower, robot.upper)
    expansion = rng.uniform(20e-6, 25e-6, n)
    zero = rng.normal(scale=3e-6, size=n)
    change = rng.uniform(5, 25, n)
    q = rng.uniform(robot.lower, robot.upper, (20, n)).clip(-3, 3)
    exact = JointErrorModel.nominal(_grown(robot, expansion, zero, change), layout)
    model = JointErrorModel(robot, layout, thermal_increment(
        robot, layout, np.r_[expansion, zero], change))
    flange = exact.base_from_flange(q)
    nominal = JointErrorModel.nominal(robot, layout).base_from_flange(q)
    moved = np.linalg.norm(flange[:, :3, 3] - nominal[:, :3, 3], axis=1)
    gap = np.linalg.norm(model.base_from_flange(q)[:, :3, 3] - flange[:, :3, 3], axis=1)
    assert moved.max() > 3e-5                    # tens of um: the effect is there
    assert gap.max() < 1e-3 * moved.max()        # and the model is it, to first order
    theta = np.r_[expansion, zero]               # the increment is the Jacobian's, exactly
    flat = thermal_jacobian(robot, layout, change) @ theta
    assert np.allclose(thermal_increment(robot, layout, theta, change).reshape(-1),
                       flat[:layout.n_coefficients], rtol=0, atol=1e-15)


def test_sensitivity_round_trips_and_prior_is_aluminium():
    prior = ThermalSensitivity.prior(6)
    assert np.allclose(prior.expansion, 23e-6) and np.allclose(prior.zero_offset, 0)
    back = ThermalSensitivity.from_dict(prior.to_dict())
    assert np.allclose(back.theta, prior.theta) and np.allclose(back.covariance, prior.covariance)
    with pytest.raises(ValueError, match="covariance"):
        ThermalSensitivity.from_dict({**prior.to_dict(), "covariance": [[1.0]]})


# --- a warming arm's loops ---------------------------------------------------------------

from robot_phm.assessment.change import Fit, change_test, pooled  # noqa: E402
from robot_phm.assessment.thermal import (loop_conditions, one_temperature, referred,  # noqa: E402
                                          thermal_pooled)
from robot_phm.estimation.measurements import Measurements  # noqa: E402
from robot_phm.model import layout_from_data  # noqa: E402
from robot_phm.monitoring.workflow import calibrate  # noqa: E402
from robot_phm.sim.synthetic import make_measurements, realistic_truth, spread_joints  # noqa: E402
from robot_phm.sim.thermal import ThermalTruth  # noqa: E402

SIGMAS = dict(sigma_joint=5e-6, sigma_position=1e-6, sigma_rotation=1e-5)


@pytest.fixture(scope="module")
def warm_arm():
    """A UR3 truth, 48 poses, its thermal truth, and a loop drawer at given temperatures."""
    from robot_phm.kinematics import load_robot

    robot = load_robot("ur3")
    q = spread_joints(robot, 48, seed=4, half_range=2.5)
    truth = realistic_truth(robot, layout_from_data(q, 1), seed=5)
    thermal = ThermalTruth(6)

    def loop(start_temps, end_temps, seed, truth=truth):
        """Readings of one loop whose joints go linearly from start_temps to end_temps."""
        temps = np.linspace(start_temps, end_temps, len(q))
        poses = np.array([truth.with_coefficients(
            truth.joint_error_coefficients + thermal_increment(
                robot, truth.layout, thermal.theta, t - 20.0)).camera_from_target(qi[None])[0]
            for qi, t in zip(q, temps)])
        data = make_measurements(truth, q, seed=seed, true_poses=poses, period=6.0, **SIGMAS)
        return replace(data.measurements, temperatures=temps)

    return robot, q, truth, thermal, loop


def _fit(robot, meas):
    stored, _, summary = calibrate(robot, meas, 1)
    return Fit.of(stored.model, stored.covariance, summary), summary


def test_one_temperature_takes_out_the_warming_under_a_loop(warm_arm):
    robot, q, truth, thermal, loop = warm_arm
    meas = loop(np.full(6, 20.0), np.array([24, 30, 28, 25, 23, 23.0]), 1)
    moved = one_temperature(meas, robot, meas.temperatures, ThermalSensitivity(
        thermal.theta, np.eye(12)))
    at_mean = truth.with_coefficients(truth.joint_error_coefficients + thermal_increment(
        robot, truth.layout, thermal.theta, meas.temperatures.mean(0) - 20.0))
    before = np.linalg.norm(meas.measured[:, :3, 3] - at_mean.camera_from_target(q)[:, :3, 3],
                            axis=1)
    after = np.linalg.norm(moved.measured[:, :3, 3] - at_mean.camera_from_target(q)[:, :3, 3],
                           axis=1)
    assert before.max() > 20e-6            # the arm grew by tens of um under the loop
    assert after.max() < 6e-6              # left: the camera's noise (1 um per axis)
    with pytest.raises(ValueError, match="6 joint temperatures per pose"):
        one_temperature(meas, robot, meas.temperatures[:, :5], thermal_sensitivity())


def thermal_sensitivity():
    return ThermalSensitivity.prior(6)


def test_conditions_are_summarised_and_recorded(warm_arm):
    robot, q, truth, thermal, loop = warm_arm
    meas = loop(np.full(6, 20.0), np.array([21, 26, 22, 21, 20.5, 20.5]), 2)
    cond = loop_conditions(meas)
    assert cond["joint_temperature_c"][1] == pytest.approx(23.0, abs=1e-6)
    assert cond["joint_spread_k"][1] == pytest.approx(6.0, abs=1e-6)
    span_h = (meas.stamps[-1] - meas.stamps[0]) / 3600
    assert cond["fastest_rate_k_per_h"] == pytest.approx(6.0 / span_h, abs=1e-3)
    assert cond["fastest_joint"] == 2 and cond["warming"]
    _, summary = _fit(robot, meas)
    assert summary["conditions"]["joint_temperature_c"] == cond["joint_temperature_c"]
    assert summary["conditions"]["sensitivity"] == "prior"
    plain = replace(meas, temperatures=None)
    assert loop_conditions(plain) is None and _fit(robot, plain)[1]["conditions"] is None
    with pytest.raises(ValueError, match="temperatures must be finite degC of shape"):
        replace(meas, temperatures=meas.temperatures[:, :5])
    with pytest.raises(ValueError, match="degC"):
        replace(meas, temperatures=meas.temperatures + 300.0)


def test_baseline_across_a_warm_up_identifies_the_sensitivity_and_compares_like_with_like(
        warm_arm):
    robot, q, truth, thermal, loop = warm_arm
    cold, warm = np.full(6, 19.0), 19.0 + np.array([9, 18, 15, 10, 8, 8.0])
    mid = 0.5 * (cold + warm)
    base = [_fit(robot, loop(t, t + 0.2, 10 + i))[0] for i, t in enumerate((cold, mid, warm))]
    temps = [t + 0.1 for t in (cold, mid, warm)]
    tb = thermal_pooled(base, temps)
    prior = ThermalSensitivity.prior(6)
    # the warm-up tells the upper arm's and forearm's expansion far better than the material
    sd = np.sqrt(np.diag(tb.sensitivity.covariance))
    assert np.all(sd[1:3] < 0.5 * np.sqrt(np.diag(prior.covariance))[1:3])
    assert np.all(np.abs(tb.sensitivity.theta - thermal.theta)[1:3] < 3 * sd[1:3])
    plain = pooled(base)
    alarms_plain, alarms = 0, 0
    for i in range(12):
        t = warm + np.random.default_rng(i).uniform(-3, 3, 6)
        fit = _fit(robot, loop(t, t, 100 + i))[0]
        alarms_plain += change_test(plain, fit, q)["arm"]["changed"]
        alarms += change_test(tb.at(t), fit, q)["arm"]["changed"]
    assert alarms_plain == 12            # as measured, every warm loop reads as a change
    assert alarms <= 1                   # like with like: alpha 0.01
    # a worn joint is still found through the thermal part's uncertainty
    c = truth.joint_error_coefficients.copy()
    c[1, 5, 1] += 3e-5                   # joint 2 ez T1: tens of um at the TCP
    worn = _fit(robot, loop(warm, warm, 200, truth=truth.with_coefficients(c)))[0]
    test = change_test(tb.at(warm), worn, q)
    assert test["arm"]["changed"] and test["causes"][0]["joint"] == 2
    # referred to 20 degC, a warm loop's model is the cold one's, within its uncertainty
    at20 = referred(_fit(robot, loop(warm, warm, 300))[0], warm, np.full(6, 20.0),
                    tb.sensitivity)
    cold20 = referred(base[0], temps[0], np.full(6, 20.0), tb.sensitivity)
    assert not change_test(cold20, at20, q)["arm"]["changed"]


def test_thermal_truth_warms_at_work_and_cools_at_rest():
    th = ThermalTruth(6)
    t = th.cold(6.0)
    assert np.allclose(t, th.ambient(6.0))
    for _ in range(240):                        # 4 h at full duty
        t = th.step(t, 60.0, 10.0, 1.0)
    rise = t - th.ambient(10.0)
    assert np.allclose(rise, th.rise_k + th.holding_k, atol=0.5)
    rested = th.step(t, 3600.0, 10.0, 0.0)      # an hour standing powered
    assert np.all(rested < t) and np.all(rested > th.ambient(10.0))


def test_compare_cli_like_with_like_and_as_measured(warm_arm, tmp_path, capsys):
    """`robot-phm compare`: two calibrations from CSVs with temperature columns, one cold and
    one warm, of an unchanged arm: no change like with like (exit 0), a change as measured
    (exit 1); a worn arm is a change either way."""
    from robot_phm.cli import main
    from robot_phm.io.csv_io import measurements_to_csv

    robot, q, truth, thermal, loop = warm_arm
    cold, warm = np.full(6, 19.0), 19.0 + np.array([9, 18, 15, 10, 8, 8.0])
    c = truth.joint_error_coefficients.copy()
    c[1, 5, 1] += 1e-4                    # joint 2 ez T1: beyond the prior-only thermal part
    paths = {}
    for name, t, arm in (("cold", cold, truth), ("warm", warm, truth),
                         ("worn", warm, truth.with_coefficients(c))):
        meas = loop(t, t + 0.1, hash(name) % 1000, truth=arm)
        csv = measurements_to_csv(tmp_path / f"{name}.csv", meas.stamps, meas.joints,
                                  meas.measured, meas.temperatures,
                                  np.full(len(meas), 21.0))
        paths[name] = tmp_path / f"{name}.json"
        assert main(["calibrate", str(csv), "--order", "1", "--out", str(paths[name]),
                     "--sigma-joint", "5e-6", "--sigma-pos", "1e-6", "--sigma-rot",
                     "1e-5"]) == 0
        assert "conditions: joints" in capsys.readouterr().out
    args = ["compare", str(paths["cold"]), str(paths["warm"]), "--sigma-pos", "1e-6",
            "--sigma-rot", "1e-5"]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "like with like" in out and "room 21.0 degC" in out and "OK: no change" in out
    assert main(args + ["--as-measured"]) == 1
    assert "WARN" in capsys.readouterr().out
    assert main(["compare", str(paths["cold"]), str(paths["worn"]), "--sigma-pos", "1e-6",
                 "--sigma-rot", "1e-5", "--json", str(tmp_path / "c.json")]) == 1
    assert "joint 2" in capsys.readouterr().out
    import json
    assert json.loads((tmp_path / "c.json").read_text())["verdict"]["level"] == "WARN"


def test_conditions_columns_are_checked(tmp_path):
    from robot_phm.io.csv_io import CsvError, read_conditions_csv

    path = tmp_path / "m.csv"
    path.write_text("stamp,q1,q2,temp_j1,ambient\n0,0,0,20.5,21\n")
    with pytest.raises(CsvError, match="missing temp_j2"):
        read_conditions_csv(path, 2)
    path.write_text("stamp,temp_j1,temp_j2,ambient\n0,20.5,293.1,21\n")
    with pytest.raises(CsvError, match=r"m.csv:2: column 'temp_j2': 293.1 is not a temperature"):
        read_conditions_csv(path, 2)
    path.write_text("stamp,temp_j1,temp_j2\n0,20.5,25\n1,20.6,25.5\n")
    temps, ambient = read_conditions_csv(path, 2)
    assert temps.tolist() == [[20.5, 25.0], [20.6, 25.5]] and ambient is None


def test_the_estimator_compares_a_warm_loop_with_its_cold_baseline_like_with_like(tmp_path):
    """Through the monitor and the history, as the estimator node runs it: loops with the
    controller's joint temperatures (on_conditions) are assessed like with like; the same warm
    loop without them reads as a change."""
    from test_monitoring import feed_loop

    from robot_phm.io.config_file import config_path
    from robot_phm.monitoring.assess import assess_loop
    from robot_phm.monitoring.monitor import HealthMonitor
    from robot_phm.monitoring.replay import format_record
    from robot_phm.planning import load_cell, load_loop
    from robot_phm.sim.truth import load_sim_truth
    from robot_phm.storage.history import History

    cell = load_cell(config_path("ur3_cell.yaml"))
    sim = load_sim_truth(config_path("sim_truth.yaml"), cell)
    loop = load_loop(config_path("ur3_loop_short.yaml"))
    rise = sim.thermal.rise_k + sim.thermal.holding_k
    history = History(tmp_path / "h.sqlite")
    records = []
    for i, share in enumerate((0.0, 0.5, 0.8, 1.0, 1.0)):
        temps = 18.0 + share * rise
        mon = HealthMonitor(cell.robot, min_poses=20)
        told = i != 4                      # the last loop: the same arm, no temperatures
        if told:
            mon.on_conditions({"stamp": -0.5, "joint_temperatures_c": temps.tolist(),
                               "speed_scaling": 1.0, "payload_kg": 0.2})
        feed_loop(mon, sim.model(cell.robot, 0.0, temperatures=temps), loop, loop_id=f"L{i}",
                  seed=20 + i)
        records.append(assess_loop(mon, f"L{i}", robot_id="r1", history=history,
                                   now=1e9 + 1800 * i)[0])
    warm = records[3]
    assert warm["conditions"]["joint_temperature_c"] == pytest.approx(18.0 + rise)
    assert warm["conditions"]["controller"] == {"samples": 1, "speed_scaling_mean": 1.0,
                                                "speed_scaling_min": 1.0, "payload_kg": 0.2}
    change = warm["change"]
    assert change["thermal"]["baseline_loops"] == 3 and change["thermal"]["tcp_m"] > 30e-6
    assert change["vs_baseline"]["verdict"]["level"] == "OK", change["vs_baseline"]["verdict"]
    assert warm["at_reference"]["reference_c"] == 20.0
    lines = "\n".join(format_record(warm))
    assert "conditions: joints" in lines and "at 20 degC" in lines and "like with like" in lines
    blind = records[4]["change"]
    assert blind["vs_baseline"]["verdict"]["level"] == "WARN"
    assert any("compared as measured" in n for n in blind["notes"])
    # the model file carries what the baseline's loops said of the sensitivity
    _, model = history.record(history.rows("r1")[3]["id"])
    assert "expansion_per_k" in model["fit"]["thermal"]


def test_warm_up_advice_from_the_joint_temperatures():
    """A first-order warm-up (tau 40 min, 20 K): not comparable while it warms fast, the time
    left estimated from the rate's decay, comparable once the rate is below the limit."""
    from robot_phm.assessment.thermal import TemperatureTrack

    track = TemperatureTrack(limit=3.0, window_s=600.0)
    assert track.advice()["comparable"] is None             # nothing known yet
    tau, rise = 2400.0, np.array([10, 20, 15, 10, 8, 8.0])
    rng = np.random.default_rng(3)

    def temps(t):
        return 20.0 + rise * (1 - np.exp(-t / tau)) + rng.normal(0, 0.05, 6)

    for t in np.arange(0.0, 1800.0, 1.0):                  # the first half hour
        track.add(t, temps(t))
    early = track.advice()
    assert early["comparable"] is False and early["fastest_joint"] == 2
    rate_now = 3600 * rise[1] / tau * np.exp(-1800 / tau)   # K/h at 30 min
    assert early["rate_k_per_h"] == pytest.approx(rate_now, rel=0.15)
    truth_left = tau * np.log(rate_now / 3.0) - 300          # the window lags by half of it
    assert early["remaining_s"] == pytest.approx(truth_left, rel=0.25)
    assert "still warming: joint 2" in early["message"]
    for t in np.arange(1800.0, 4 * 3600.0, 1.0):
        track.add(t, temps(t))
    late = track.advice()
    assert late["comparable"] and "comparable: joint" in late["message"]
    first_ok = tau * np.log(3600 * rise[1] / tau / 3.0)      # when the rate fell below 3 K/h
    assert late["warm_up_s"] is not None and late["warm_up_s"] < 4 * 3600
    assert late["warm_up_s"] == pytest.approx(first_ok + 300, rel=0.2)


def test_a_periodic_loop_waits_for_the_warm_up_at_most_so_long():
    from robot_phm.planning.executor import warm_up_hold

    warming = {"comparable": False, "message": "still warming: joint 2 at +8.0 K/h (limit 3 K/h)"}
    assert "waiting for the warm-up (still warming: joint 2" in warm_up_hold(warming, 60, 7200)
    assert warm_up_hold(warming, 7200, 7200) is None          # waited long enough: run
    assert warm_up_hold({"comparable": True, "message": ""}, 0, 7200) is None
    assert warm_up_hold({"comparable": None, "message": ""}, 0, 7200) is None   # not known
    assert warm_up_hold(None, 0, 7200) is None                # no temperatures: no waiting
