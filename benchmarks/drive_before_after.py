"""What the drive changed: the designs of two runs of the paper's study side by side.

Reads the tables of two finished runs (``tables.json``) — BEFORE, e.g. the idealised
continuous loop (configs/paper-continuous.yaml), and AFTER, e.g. the drive of
configs/paper.yaml — and prints markdown: for every Table I design the first and last
0 dB crossover, PM, GM, M_S, TV1/TV2 and the verdict, before → after; then the same
(with the rigid-body P frequency √(K_P/m)/2π) for every radius × controller design of
Tables II–IV.

    .venv/bin/python benchmarks/drive_before_after.py BEFORE_RUN AFTER_RUN
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

T1_COLS = ("crossover first [Hz]", "crossover last [Hz]", "PM [deg]", "GM [dB]", "M_S",
           "TV1", "TV2")


def _fmt(v, col: str = "") -> str:
    if isinstance(v, float):
        return f"{v:.3g}"
    if v is None:  # the tables write an infinite margin (no phase crossing) as null
        return "∞" if col == "GM [dB]" else "—"
    return str(v)


def _pair(a: dict, b: dict, col: str) -> str:
    return f"{_fmt(a.get(col), col)} → {_fmt(b.get(col), col)}"


def _short(verdict: str) -> str:
    return "meets" if str(verdict).startswith("meets") else str(verdict)


def table1(before: dict, after: dict) -> list[str]:
    out = ["| l [m] | " + " | ".join(T1_COLS) + " | verdict |",
           "|---" * (len(T1_COLS) + 2) + "|"]
    for a, b in zip(before["table1"], after["table1"], strict=True):
        cells = [_pair(a, b, c) for c in T1_COLS]
        out.append(f"| {a['length [m]']:g} | " + " | ".join(cells) +
                   f" | {_short(a['verdict'])} → {_short(b['verdict'])} |")
    return out


DESIGN_COLS = ("rigid-body P frequency [Hz]", "crossover last [Hz]", "PM [deg]", "M_S",
               "TV1", "TV2")


def designs(before: dict, after: dict) -> list[str]:
    out = ["| design | " + " | ".join(DESIGN_COLS) + " | verdict |",
           "|---" * (len(DESIGN_COLS) + 2) + "|"]
    for a, b in zip(before["tradeoff"], after["tradeoff"], strict=True):
        name = f"{1e3 * a['radius [m]']:g} mm {a['controller']}"
        cells = [_pair(a, b, c) for c in DESIGN_COLS]
        out.append(f"| {name} | " + " | ".join(cells) +
                   f" | {_short(a['verdict'])} → {_short(b['verdict'])} |")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("before", type=Path)
    ap.add_argument("after", type=Path)
    args = ap.parse_args()
    before, after = (json.loads((p / "tables.json").read_text(encoding="utf-8"))
                     for p in (args.before, args.after))
    print("\n".join(table1(before, after)))
    print()
    print("\n".join(designs(before, after)))


if __name__ == "__main__":
    main()
