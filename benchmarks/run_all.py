"""Run every benchmark in this folder one after the other (``make bench``); each prints its own figures.

The research probes that produced docs/findings.md live in ``experiments/`` and are run one at a time, by hand.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent


#: scripts that measure a trained run: they take the demo's (``make demo``) and are skipped without it
DEMO = HERE.parent / "runs" / "demo"
NEEDS_DEMO = {
    "bench_fusion_modes.py": ["--run", str(DEMO / "run")],
    "bench_learnability.py": ["--data", str(DEMO / "data"), "--garment", "tshirt", "--steps", "100", "--overfit", "50"],
    "bench_predict_vs_sim.py": ["--data", str(DEMO / "data"), "--run", str(DEMO / "run"), "--garment", "tshirt"],
}


def main() -> int:
    argparse.ArgumentParser(description=__doc__.split("\n\n")[0]).parse_args()
    failed = []
    for script in sorted(HERE.glob("bench_*.py")):
        print(f"\n=== {script.name} ===", flush=True)
        args = NEEDS_DEMO.get(script.name, [])
        if args and not (DEMO / "run" / "dataset.json").exists():
            print(f"skipped: needs a trained demo run in {DEMO} (make demo)")
            continue
        if subprocess.run([sys.executable, str(script), *args]).returncode != 0:
            failed.append(script.name)
    if failed:
        print(f"failed: {', '.join(failed)}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
