"""Write the paper presets of sim_core/presets/ from the Scenario defaults.

The Scenario defaults are the values printed in Section 4 (Case 1) with NOTES.md's readings;
Case 2 adds +10 % on m11, m22, m33 (NOTES item 10) and the disturbance (50). The "-k2000"
presets apply the smallest change NOTES reports to survive 500 s: delta = 0.02, K2 = 2000.
Run: python scripts/make_paper_presets.py
"""

from pathlib import Path
from typing import Any

from sim_core.scenario import Scenario

OUT = Path(__file__).resolve().parents[1] / "sim_core" / "presets"

#: per case: its changes to the Scenario defaults, what the case is, and how it is set up
CASES: dict[str, tuple[dict[str, Any], str, str]] = {
    "paper-case-1": (
        {},
        "Paper, Case 1 (nominal masses, disturbance 49)",
        "nominal masses, disturbance (49)",
    ),
    "paper-case-2": (
        {"vehicle": {"mass_scale": (1.1, 1.1, 1.1)}, "disturbance": {"kind": "paper-50"}},
        "Paper, Case 2 (masses +10 %, disturbance 50)",
        "masses m11, m22, m33 10 % above nominal (the paper says 'perturbed by 10 %' without a "
        "direction; +10 % is the reading of docs/paper-notes.md), disturbance (50)",
    ),
}
LAWS = {"ppc": ("paper's law", "(32)"), "com": ("comparison law", "(51)")}
FIX = "K2 = 2000, delta = 0.02"


def description(case: str, law: str, k2000: bool, setup: str) -> str:
    """What sets the preset apart in its first sentence (the listing shows that sentence,
    without its long aside if the line is too long), then the rest."""
    name, eq = LAWS[law]
    if k2000:
        first = f"{case}, {name}, {FIX}."
        gains = (
            "the smallest change to the printed gains that runs 500 s (delta in m^2); "
            "T_d = 0.05 s, which the paper does not print"
        )
    else:
        first = f"{case}, {name}, printed gains."
        gains = "delta = 1 m^2 and T_d = 0.05 s, which the paper does not print"
    return f"{first} The {name} {eq}; trajectory (48), {setup}; every value the paper prints; {gains}."


def main() -> None:
    for base, (changes, case, setup) in CASES.items():
        for law in LAWS:
            for k2000 in (False, True):
                controller: dict[str, Any] = {"law": law}
                data = {**changes, "duration": 500.0, "controller": controller}
                name = base
                if k2000:
                    controller["gains"] = {"K2": 2000.0, "delta": 0.02}
                    name += "-k2000"
                if law == "com":
                    name += "-com"
                data["name"] = name
                data["description"] = description(case, law, k2000, setup)
                sc = Scenario.model_validate(data)
                (OUT / f"{name}.json").write_text(sc.model_dump_json(indent=2) + "\n")
                print("wrote", name)


if __name__ == "__main__":
    main()
