"""Regenerate ``smoke.json``: run configs/smoke.yaml and store its table values.

Run from the repository root: ``.venv/bin/python tests/golden/make_golden.py``.
Only do this when a change is *meant* to move the numbers, and say why in the commit.
"""

from __future__ import annotations

import json
import pathlib
import subprocess
import sys
import tempfile

HERE = pathlib.Path(__file__).resolve().parent
ROOT = HERE.parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from test_pipeline import _golden_values  # noqa: E402


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        p = subprocess.run([sys.executable, "-m", "cddopt", "run",
                            str(ROOT / "configs/smoke.yaml"), "--quiet", "--out", "run",
                            "--cache", "cache"], cwd=tmp, check=False, capture_output=True,
                           text=True)
        if p.returncode not in (0, 1):
            raise SystemExit(p.stderr)
        rep = subprocess.run([sys.executable, "-m", "cddopt", "report", "run", "--format",
                              "json"], cwd=tmp, check=True, capture_output=True, text=True)
    values = _golden_values(json.loads(rep.stdout))
    out = {"study": "configs/smoke.yaml", "rtol_gain": 0.02, "atol_gain": 1.0, "rtol_tv": 0.01,
           "values": values}
    (HERE / "smoke.json").write_text(json.dumps(out, indent=1, sort_keys=True) + "\n")
    print(f"wrote {len(values)} values to {HERE / 'smoke.json'}")


if __name__ == "__main__":
    main()
