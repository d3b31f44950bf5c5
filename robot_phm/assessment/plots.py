"""PNG plots of an assessment: error distributions and joint error functions with bands."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..kinematics import forward  # noqa: E402
from ..model import ERROR_COMPONENTS, JointErrorModel  # noqa: E402
from .accuracy import align_deviation  # noqa: E402
from .health import JointErrorFunction, flange_model  # noqa: E402


def plot_error_distribution(model: JointErrorModel, q, path) -> Path:
    """Histogram of attained - commanded in X, Y, Z and 3-D (mm) over evaluation joints q,
    base and tool aligned as every accuracy figure is."""
    p = align_deviation(forward(model.robot, q), flange_model(model).base_from_flange(q),
                        axis_frame=model.robot.origins[0]).position
    data = [p[:, 0], p[:, 1], p[:, 2], np.linalg.norm(p, axis=1)]
    fig, axes = plt.subplots(1, 4, figsize=(14, 3.2), constrained_layout=True)
    for ax, values, label in zip(axes, data, ("X", "Y", "Z", "3-D")):
        ax.hist(values * 1e3, bins=40, color="#3b6ea5")
        ax.set_xlabel(f"{label} error (mm)")
        ax.set_title(f"{label}: mean {values.mean() * 1e3:.3f}, max |.| "
                     f"{np.abs(values).max() * 1e3:.3f} mm", fontsize=9)
    axes[0].set_ylabel("poses")
    fig.suptitle(f"TCP position error over {len(q)} evaluation poses ({model.robot.name})")
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_joint_errors(functions: list[JointErrorFunction], path) -> Path:
    """Grid of each joint's six error functions with 95 % bands (um and arc-seconds)."""
    joints = sorted({f.joint for f in functions})
    fig, axes = plt.subplots(len(joints), 6, figsize=(16, 2.1 * len(joints)), sharex="row",
                             constrained_layout=True)
    for f in functions:
        ax = axes[joints.index(f.joint), ERROR_COMPONENTS.index(f.component)]
        scale, unit = (1e6, "um") if f.component.startswith("d") else (180 / np.pi * 3600, '"')
        deg = np.degrees(f.angles)
        ax.fill_between(deg, (f.values - 1.96 * f.sigma) * scale,
                        (f.values + 1.96 * f.sigma) * scale, color="#f2b134", alpha=0.4, lw=0)
        ax.plot(deg, f.values * scale, color="#a23b3b", lw=1.2)
        ax.axhline(0, color="0.6", lw=0.5)
        ax.set_title(f"joint {f.joint} {f.component} ({unit})", fontsize=8)
        ax.tick_params(labelsize=7)
    for ax in axes[-1]:
        ax.set_xlabel("joint angle (deg)", fontsize=8)
    fig.suptitle("Identified joint error functions with 95 % confidence bands")
    path = Path(path)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def plot_trend(hours, means, intervals, path, *, threshold: float | None = None,
               life: dict | None = None, baseline_index: int = 0) -> Path:
    """Mean TCP error (mm) per assessment with its 95 % interval over operating time (h), the
    threshold, and the remaining-life extrapolation from the latest value with its band (the
    Theil-Sen rate's 95 % interval of assessment.drift.remaining_life)."""
    hours, means = np.asarray(hours, float), np.asarray(means, float)
    t = hours - hours[baseline_index]
    fig, ax = plt.subplots(figsize=(9, 3.6), constrained_layout=True)
    low = np.array([m - (iv or (m, m))[0] for m, iv in zip(means, intervals)])
    high = np.array([(iv or (m, m))[1] - m for m, iv in zip(means, intervals)])
    ax.errorbar(t, means * 1e3, yerr=np.vstack([low, high]) * 1e3, fmt="o", color="#3b6ea5",
                ecolor="#3b6ea5", capsize=3, ms=4, label="mean TCP error, 95 % interval")
    if threshold is not None:
        ax.axhline(threshold * 1e3, color="#a23b3b", lw=1, ls="--", label="threshold")
    life = life or {}
    if life.get("status") == "estimated":
        rate, (r_lo, r_hi) = life["rate_per_hour"], life["rate_per_hour_95"]
        # To where the slow end of the band reaches the threshold, but not beyond ten times the
        # span the assessments cover (a band to 1e6 h would flatten the picture).
        span = max(float(np.ptp(t)), 1e-3)
        end = t[-1] + min(max(life["hours_95"][1], life["hours"] or 0.0), 10 * span)
        ahead = np.linspace(t[-1], end, 50)
        ax.plot(ahead, (means[-1] + rate * (ahead - t[-1])) * 1e3, color="#f2b134",
                label=f"extrapolation: {life['message']}")
        ax.fill_between(ahead, (means[-1] + r_lo * (ahead - t[-1])) * 1e3,
                        (means[-1] + r_hi * (ahead - t[-1])) * 1e3, color="#f2b134", alpha=0.3,
                        lw=0)
        if threshold is not None:
            ax.set_ylim(top=max(threshold * 1.1, means.max() * 1.1) * 1e3)
    ax.set_xlabel("operating time since the baseline (h)")
    ax.set_ylabel("mean TCP error (mm)")
    ax.legend(fontsize=8, loc="upper left")
    ax.set_title(f"Trend over {len(means)} assessment(s)" + (
        "" if life.get("status") == "estimated" else f": {life.get('message', '')}"), fontsize=9)
    path = Path(path)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def plot_compensation(errors: dict, path) -> Path:
    """Histograms of the expected flange error (mm, compensation_errors) as it is, with the
    constant part compensated, and with the full compensation."""
    fig, ax = plt.subplots(figsize=(8, 3.4), constrained_layout=True)
    top = max(float(np.nanmax(errors["before"])), 1e-9) * 1e3
    bins = np.linspace(0.0, top, 50)
    for key, label, colour in (("before", "not compensated", "#a23b3b"),
                               ("constant", "constant part (kinematics file)", "#f2b134"),
                               ("full", "full compensation", "#3b6ea5")):
        values = errors[key][np.isfinite(errors[key])] * 1e3
        ax.hist(values, bins=bins, alpha=0.6, color=colour,
                label=f"{label}: mean {values.mean():.3f} mm")
    ax.set_xlabel("expected flange position error over the volume (mm, base and tool "
                  "aligned, under the model's posterior)")
    ax.set_ylabel("poses")
    ax.legend(fontsize=8, loc="upper right")       # errors pile up on the left
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
