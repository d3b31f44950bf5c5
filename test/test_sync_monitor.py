"""Pure helpers of the nodes: the pair synchroniser and the measurement monitor."""

from robot_phm.io.sync import PairSync
from robot_phm.sensing.monitor import MeasurementMonitor, MonitorThresholds
from robot_phm.sensing.stereo import StereoMeasurement


def test_pair_sync_pairs_nearest_within_tolerance_and_counts_drops():
    sync = PairSync(tolerance=0.002)
    assert sync.push(0, 1.000, "L1") == []
    assert sync.push(1, 1.010, "R_far") == []            # too far from L1
    assert sync.push(0, 1.0105, "L2") == [(1.0105, "L2", 1.010, "R_far")]
    assert sync.dropped == 1                              # L1 can no longer pair
    assert sync.push(1, 1.005, "R_old") == []             # older than the last pair
    assert sync.dropped == 2
    exact = PairSync(tolerance=0.0)
    exact.push(1, 2.0, "R")
    assert exact.push(0, 2.0, "L") == [(2.0, "L", 2.0, "R")]


def test_pair_sync_starts_again_when_the_stamps_step_back():
    """A camera restart or a clock step sends stamps from far behind the last pair: they pair
    again (every later image was dropped for ever), counted; a late image is still dropped."""
    sync = PairSync(tolerance=0.002)
    sync.push(0, 100.0, "L")
    assert sync.push(1, 100.0, "R")
    assert sync.push(0, 99.99, "late") == [] and sync.dropped == 1
    sync.push(0, 3.0, "L after restart")
    assert sync.push(1, 3.001, "R after restart") == [(3.0, "L after restart", 3.001,
                                                       "R after restart")]
    assert sync.restarts == 1
    assert sync.push(0, 3.5, "L2") == [] and sync.push(1, 3.5, "R2")


def test_monitor_levels():
    monitor = MeasurementMonitor(window=10)
    limits = MonitorThresholds(input_timeout=1.0)
    assert monitor.status(0.0, limits)[0] == "STALE"
    ok = StereoMeasurement(True, reprojection_rms_px=0.05, self_check={"scale_error": 1e-5})
    bad = StereoMeasurement(False, "too few corners seen in both views (2 < 8; left 2, right 30)")
    for i in range(10):
        monitor.record(ok if i % 4 == 0 else bad, now=0.1 * i)
    level, message, values = monitor.status(1.0, limits)
    assert level == "WARN" and "target found in 30% of frames" in message
    assert values["rejected too few corners seen in both views"] == 7
    assert values["frame_rate_hz"] == 10.0
    assert monitor.status(2.5, limits)[0] == "STALE"
    # The rig check judges the board scale against its own sd, over the latest frames.
    fine = StereoMeasurement(True, reprojection_rms_px=0.05,
                             self_check={"scale_error": 1.5e-4, "scale_sd": 1e-4})
    for i in range(10):
        monitor.record(fine, now=3.0 + 0.1 * i)
    level, _, values = monitor.status(4.0, limits)
    assert level == "OK" and values["rig_check"] == "consistent"      # 1.5 sd per frame, 4.7 sd
    drift = StereoMeasurement(True, reprojection_rms_px=0.05,
                              self_check={"scale_error": 2e-3, "scale_sd": 1e-4})
    for i in range(10):
        monitor.record(drift, now=4.0 + 0.1 * i)
    level, message, values = monitor.status(5.0, limits)
    assert level == "WARN" and values["rig_check"] == "inconsistent"
    assert "rig calibration inconsistent" in message and "+2000 +- 32 ppm" in message
