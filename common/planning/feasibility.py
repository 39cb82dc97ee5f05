"""The kinematic feasibility check (KF) of the lateral command, paper §III-D."""

from __future__ import annotations


def feasibility_check(
    d0: float, d0_dot: float, a_lat: float, horizon: float = 1.0, lat_acc_max: float = 3.0
) -> tuple[float, float, float]:
    """Terminal lateral state (d_f, ḋ_f, d̈_f) of the quintic for the commanded offset ``a_lat`` [m].

    Δd = a_lat − d0 is the displacement asked for; d̈_max = lat_acc_max · sign(Δd) with sign(0) = +1;
    Δd_max = ḋ0·T + ½·d̈_max·T² is how far constant d̈_max gets in the horizon T. Cases:

    - |Δd_max| < |Δd| (out of reach): (d0 + Δd_max, ḋ0 + d̈_max·T, d̈_max) — go as far as the limit allows;
    - otherwise (within reach, Δd = 0 included): (a_lat, 0, 0) — arrive at rest on the offset.

    Exactly as in the paper, the test compares magnitudes only: when moving away from the target fast
    enough that |Δd_max| ≥ |Δd| with Δd_max of the wrong sign, the command counts as reachable.
    """
    delta_d = a_lat - d0
    d_ddot_max = lat_acc_max if delta_d >= 0.0 else -lat_acc_max
    delta_d_max = d0_dot * horizon + 0.5 * d_ddot_max * horizon * horizon
    if abs(delta_d_max) < abs(delta_d):
        return d0 + delta_d_max, d0_dot + d_ddot_max * horizon, d_ddot_max
    return a_lat, 0.0, 0.0
