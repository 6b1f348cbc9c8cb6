"""Run every benchmark in this folder one after the other (``make bench``); each prints its own figures."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent


#: scripts that measure a trained run: they take the demo's (``make demo``) and are skipped without it
DEMO = HERE.parent / "runs" / "demo"
NEEDS_DEMO = {
    "bench_crossfit.py": ["--data", str(DEMO / "data"), "--garment", "tshirt", "--steps", "100"],
    "bench_error_budget.py": ["--run", str(DEMO / "run")],
    "bench_fusion_modes.py": ["--run", str(DEMO / "run")],
    "bench_generalisation.py": ["--data", str(DEMO / "data"), "--garment", "tshirt", "--draws", "2"],
    "bench_kernel_cv.py": ["--data", str(DEMO / "data"), "--garment", "tshirt", "--weights", "10", "30",
                           "--widths", "0.5", "1", "--components", "32"],
    "bench_linear_bases.py": ["--data", str(DEMO / "data"), "--garment", "tshirt"],
    "bench_predict_vs_sim.py": ["--data", str(DEMO / "data"), "--run", str(DEMO / "run"), "--garment", "tshirt"],
    "bench_sim_repeatability.py": ["--data", str(DEMO / "data"), "--garment", "tshirt"],
    "bench_sim_still.py": ["--data", str(DEMO / "data"), "--frames", "12", "--set", "air_damping=10"],
}


def main() -> int:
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
