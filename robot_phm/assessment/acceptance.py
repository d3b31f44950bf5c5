"""Whether an assessment's model may be trusted to move the arm: its checks, written down.

Every assessment's model is a candidate. These checks are run on it and stored with it; it
moves the arm (compensation) only once accepted, by an operator or by a launch file's
`auto_accept: checks-pass` policy, and only while it is the robot's active model
(storage.history: accept, activate, active).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class AcceptanceLimits:
    """The stated limits of the checks."""

    max_chi2_per_dof: float = 3.0            # with a group kept as given
    # estimated sigma x given: beyond it the readings are not what their data sheet says (the
    # simulated cell at 4x speed: joints 3.9 x, from the stamps' timing)
    variance_factor_range: tuple[float, float] = (0.2, 5.0)
    max_condition: float = 1000.0            # of the whitened, scaled Jacobian


def model_checks(record: dict, limits: AcceptanceLimits | None = None) -> dict:
    """Return the checks of an assessment record: {"passed": bool, "checks": [{"name", "ok",
    "detail"}]}; a check whose input the record lacks fails (no figure, no trust)."""
    limits = limits or AcceptanceLimits()
    fit = record.get("fit") or {}
    checks = []

    def add(name: str, ok: bool, detail: str) -> None:
        checks.append({"name": name, "ok": bool(ok), "detail": detail})

    status = fit.get("status", "missing")
    add("converged", status == "converged", f"fit status {status}: {fit.get('message', '')}")
    chi2 = fit.get("chi2_per_dof")
    groups = fit.get("variance_factors") or {}
    kept = [g for g, v in groups.items() if not v.get("estimated")]
    # Against the given sigmas chi2/dof is the groups' factors squared, pooled: where every
    # group's noise was estimated it says how optimistic the data sheet was (the factors'
    # check below); where one was kept as given it is the only check of the noise model.
    known = chi2 is not None and np.isfinite(chi2)
    add("chi2/dof", known and (not kept or chi2 <= limits.max_chi2_per_dof),
        f"chi2/dof {chi2 if not known else round(chi2, 3)} against the given sigmas; "
        + (f"{', '.join(kept)} kept as given: limit {limits.max_chi2_per_dof:g}" if kept else
           "every group's noise estimated (the factors below)"))
    lo, hi = limits.variance_factor_range
    factors = {g: v["factor"] for g, v in groups.items() if v.get("estimated")}
    off = {g: f for g, f in factors.items() if not lo <= f <= hi}
    add("variance factors", not off,
        "estimated sigma factors " + (", ".join(f"{g} {f:.2f}" for g, f in factors.items())
                                      or "none") + f" (limits {lo:.2f}-{hi:.2f})")
    condition = fit.get("condition")
    add("identifiable", condition is not None and np.isfinite(condition)
        and condition <= limits.max_condition and fit.get("free_parameters", 0) > 0,
        f"condition {condition if condition is None else round(condition, 1)} (limit "
        f"{limits.max_condition:g})")
    change = record.get("change") or {}
    base = (change.get("vs_baseline") or {}).get("verdict") or {}
    add("rig unchanged", not base.get("rig_moved", False),
        "the change test says the camera or the target moved" if base.get("rig_moved") else
        ("no rig change against the baseline" if base else "no baseline to compare with"))
    add("no change warning", base.get("level", "OK") != "WARN",
        base.get("message", "no change test") if base else "no change test (the baseline)")
    return {"passed": all(c["ok"] for c in checks), "checks": checks,
            "limits": {"max_chi2_per_dof": limits.max_chi2_per_dof,
                       "variance_factor_range": list(limits.variance_factor_range),
                       "max_condition": limits.max_condition}}


def failed_checks(checks: dict) -> list[str]:
    """Return the failed checks of `model_checks` as 'name: detail' lines."""
    return [f"{c['name']}: {c['detail']}" for c in checks["checks"] if not c["ok"]]
