"""The benchmark suite in one command: runs each figure's script and prints its table.

    python3 benchmarks/run_all.py [--quick] [--with-reproduce] [--skip-wall]

Figures (goals from issue 8, this 2-core machine, 1 process):
  bench_control.py      CBF-QP step, whole control step, closed-loop sim speed (no camera, camera)
  bench_embedded.py     embedded model inference per 320x240 frame on 1 thread, weights size
  bench_risk_service.py risk service round trip over HTTP, tiny LLaVA, p50 / p95
  bench_wall_loop.py    wall-mode control rate and worst step lag with the tiny HTTP server
  bench_reproduce.py    `alphaadj reproduce --runs 25`, 2 jobs (about 15 min; --with-reproduce)
  machine_speed.py      a fixed workload timed beside the figures: higher = slower machine then
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from machine_speed import reference_ms  # noqa: E402


def run(script: str, *args: str) -> tuple[int, str, float]:
    env = dict(os.environ, HF_HUB_OFFLINE="1", PYTHONUNBUFFERED="1")
    start = time.perf_counter()
    proc = subprocess.run([sys.executable, str(HERE / script), *args], capture_output=True,
                          text=True, env=env)
    return proc.returncode, proc.stdout + proc.stderr[-2000:], time.perf_counter() - start


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="fewer samples everywhere")
    ap.add_argument("--with-reproduce", action="store_true", help="also time reproduce --runs 25")
    ap.add_argument("--skip-wall", action="store_true", help="skip the 30 s wall-mode run")
    args = ap.parse_args(argv)
    plan = [("bench_control.py", ["--quick"] if args.quick else []),
            ("bench_embedded.py", ["--frames", "100" if args.quick else "500"]),
            ("bench_risk_service.py", ["--requests", "50"] if args.quick else [])]
    if not args.skip_wall:
        plan.append(("bench_wall_loop.py", ["--seconds", "10" if args.quick else "30"]))
    if args.with_reproduce:
        plan.append(("bench_reproduce.py", ["--runs", "25", "--jobs", "2"]))
    failures = 0
    print(f"machine: {os.cpu_count()} CPUs, {os.uname().machine}, load {os.getloadavg()[0]:.1f}, "
          f"machine ref {reference_ms():.1f} ms (benchmarks/machine_speed.py)")
    for script, extra in plan:
        code, out, seconds = run(script, *extra)
        failures += code != 0
        print(f"\n## {script} ({seconds:.0f} s{', FAILED' if code else ''})")
        lines = [ln for ln in out.splitlines() if ln.strip() and "it/s]" not in ln
                 and "rollout/s" not in ln and "Loading weights" not in ln]
        print("\n".join(lines[-25:]))
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
