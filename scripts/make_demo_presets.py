"""Write the three demo presets of sim_core/presets/ (demo-sinusoid, demo-circle, demo-figure-eight).

The demo presets are design work for the live dashboard, not a weakened paper: the law is the
paper's (32), the vehicle and the options are the paper's, and every value that differs from
Section 4.1 (or from the NOTES defaults delta = 1 m^2, T_d = 0.05 s) is listed in the preset's
``description`` and explained in docs/demo-presets.md. The study that chose the values is
scripts/demo_study.py, which imports ``DEMOS`` and ``scenario`` from here.

Run: python scripts/make_demo_presets.py
"""

from __future__ import annotations

import math
from pathlib import Path

from sim_core.scenario import Scenario

OUT = Path(__file__).resolve().parents[1] / "sim_core" / "presets"

#: One controller for all three demos (the paper's printed value in brackets).
GAINS = {
    "K1": (0.1, 0.1, 0.15),  # (0.01, 0.01, 4)
    "K2": 50.0,  # (50) kept
    "K3": (5.0, 1.0, 50.0, 1.0, 30.0),  # (50, 40, 50, 40, 30): k11, k12, k23 lowered
    "gamma": 50.0,  # (50) kept
    "gamma_chi": 0.1,  # (0.1) kept
    "Gamma": 0.5,  # (200)
    "sigma": 0.001,  # (0.001) kept
    "H": (5.0, 5.0, 5.0),  # (200, 200, 200)
    "Omega": (0.001, 0.001, 0.001),  # (0.01, 0.01, 0.01)
    "T_d": 0.01,  # not printed; NOTES default 0.05
    "delta": 0.03,  # not printed; NOTES default 1.0
}

#: Steady-state funnel half-widths and decay rates, all three demos.
POS_INF = 0.8  # m   (paper 0.1)
PSI_INF = 0.35  # rad (paper 0.04)
MU_POS = 0.1  # 1/s (paper 0.1)
MU_PSI = 0.05  # 1/s (paper 0.1)


def funnel(x0: tuple[float, float], y0: tuple[float, float], psi0: tuple[float, float]) -> dict:
    """Funnel with the given (ebar0, elow0) per axis and the common steady state."""

    def axis(start, inf, mu):
        return {"ebar0": start[0], "ebar_inf": inf, "elow0": start[1], "elow_inf": inf, "mu": mu}

    return {
        "x": axis(x0, POS_INF, MU_POS),
        "y": axis(y0, POS_INF, MU_POS),
        "psi": axis(psi0, PSI_INF, MU_PSI),
    }


_COMMON_TEXT = (
    "Law (32), vehicle and options as in the paper. Changed from Section 4.1 (reasons in "
    "docs/demo-presets.md): funnel steady state +-0.8 m, +-0.8 m, +-0.35 rad (paper 0.1, 0.1, "
    "0.04: the outer gain ~1/(ebar*elow)^2 must stay below ~1/T_d or the loop chatters), yaw "
    "funnel rate mu_psi 0.05 (0.1), funnel start widened to ~2x the initial error; "
    "K1 (0.1, 0.1, 0.15) (0.01, 0.01, 4); K3 (5, 1, 50, 1, 30) (50, 40, 50, 40, 30); "
    "Gamma 0.5 (200), H 5 (200), Omega 0.001 (0.01): adaptation over tens of seconds, not "
    "milliseconds; T_d 0.01 s and delta 0.03 m^2 (the paper prints neither; elsewhere the "
    "defaults of docs/paper-notes.md, 0.05 s and 1 m^2); "
    "initial surge speed = path speed (paper: at rest). Kept: K2 50, gamma 50, gamma_chi 0.1, "
    "sigma 0.001, M_hat(0) = diag(200, 50, 20), Theta_hat(0) = 0, integrator defaults."
)

#: name -> (Scenario fields, one-line story)
DEMOS: dict[str, tuple[dict, str]] = {
    "demo-sinusoid": (
        {
            "duration": 250.0,
            "reference": {"kind": "paper"},  # (48) as printed: 0.5 m/s, 10 m, 0.004 pi rad/s
            "disturbance": {"kind": "current", "speed": 0.2, "direction": math.pi / 2},
            "funnel": funnel((3.0, 5.0), (5.0, 3.0), (2.0, 1.0)),
            "initial": {"eta": (-2.0, 2.0, 0.0), "nu": (0.5, 0.0, 0.0)},
        },
        "Demo: the paper's sinusoid (48) in a steady 0.2 m/s cross current (toward +y), from the "
        "paper's initial offset (-2 m, 2 m, heading 0; 45 deg off the approach angle).",
    ),
    "demo-circle": (
        {
            "duration": 275.0,
            "reference": {
                "kind": "circle",
                "center": (0.0, 0.0),
                "radius": 20.0,
                "angular_rate": 0.025,
                "phase": -math.pi / 2,
            },
            "disturbance": {
                "kind": "gauss-markov",
                "mean_speed": 0.2,
                "mean_direction": math.pi / 2,
                "sigma": 0.05,
                "time_constant": 30.0,
                "seed": 1,
            },
            "funnel": funnel((3.0, 6.0), (3.0, 6.0), (1.0, 2.0)),
            "initial": {"eta": (-3.0, -23.0, 0.0), "nu": (0.5, 0.0, 0.0)},
        },
        "Demo: 1.1 laps of a 20 m circle at 0.5 m/s in a Gauss-Markov current (mean 0.2 m/s "
        "toward +y, 0.05 m/s per axis, 30 s, seed 1), starting 3 m behind and 3 m outside, "
        "45 deg off the approach angle.",
    ),
    "demo-figure-eight": (
        {
            "duration": 275.0,
            "reference": {
                "kind": "figure-eight",
                "center": (0.0, 0.0),
                "half_width_x": 25.0,
                "half_width_y": 12.5,
                "angular_rate": 0.025,
            },
            "disturbance": {
                "kind": "gauss-markov",
                "mean_speed": 0.2,
                "mean_direction": math.pi / 4,
                "sigma": 0.05,
                "time_constant": 30.0,
                "seed": 2,
            },
            "funnel": funnel((3.0, 6.0), (5.0, 3.0), (1.6, 1.0)),
            "initial": {"eta": (-3.0, 2.0, 0.0), "nu": (0.88, 0.0, 0.0)},
        },
        "Demo: 1.1 figure-eights (50 m x 25 m, 0.63-0.88 m/s) in a Gauss-Markov current (mean "
        "0.2 m/s toward 45 deg, 0.05 m/s per axis, 30 s, seed 2), starting 3 m behind and 2 m "
        "to the side, 34 deg off the approach angle.",
    ),
}


def scenario(name: str) -> Scenario:
    """The demo preset ``name`` as a validated Scenario."""
    fields, story = DEMOS[name]
    data = {
        "name": name,
        "description": f"{story} {_COMMON_TEXT}",
        "record_rate": 100.0,
        **fields,
        "controller": {"law": "ppc", "gains": dict(GAINS)},
    }
    return Scenario.model_validate(data)


def main() -> None:
    for name in DEMOS:
        sc = scenario(name)
        (OUT / f"{name}.json").write_text(sc.model_dump_json(indent=2) + "\n")
        print("wrote", name)


if __name__ == "__main__":
    main()
