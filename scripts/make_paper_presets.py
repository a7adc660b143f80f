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

CASES: dict[str, tuple[dict[str, Any], str]] = {
    "paper-case-1": ({}, "Paper, Case 1: trajectory (48), disturbance (49), nominal masses"),
    "paper-case-2": (
        {"vehicle": {"mass_scale": (1.1, 1.1, 1.1)}, "disturbance": {"kind": "paper-50"}},
        "Paper, Case 2: masses +10 % (NOTES 10), disturbance (50)",
    ),
}
LAWS = {"ppc": "the paper's law (32)", "com": "the comparison law (51)"}


def main() -> None:
    for base, (changes, text) in CASES.items():
        for law, law_text in LAWS.items():
            for k2000 in (False, True):
                controller: dict[str, Any] = {"law": law}
                data = {**changes, "duration": 500.0, "controller": controller}
                name = base
                desc = f"{text}; {law_text}; every printed value, NOTES defaults"
                if k2000:
                    controller["gains"] = {"K2": 2000.0, "delta": 0.02}
                    name += "-k2000"
                    desc += "; with the smallest change that runs 500 s (NOTES): delta = 0.02 m^2, K2 = 2000"
                else:
                    desc += " (delta = 1 m^2, T_d = 0.05 s)"
                if law == "com":
                    name += "-com"
                data["name"] = name
                data["description"] = desc + "."
                sc = Scenario.model_validate(data)
                (OUT / f"{name}.json").write_text(sc.model_dump_json(indent=2) + "\n")
                print("wrote", name)


if __name__ == "__main__":
    main()
