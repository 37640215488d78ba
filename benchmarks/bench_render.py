"""Egocentric frame render time (median over N frames) per environment; prints figures.

    python benchmarks/bench_render.py [--frames 50] [--width 320 --height 240]

Wall times depend on the machine's load (the environments are interleaved so that both see
the same); the process CPU time per frame is less sensitive to it.
"""

from __future__ import annotations

import argparse
import statistics
import time

from alphaadj_drake.diagrams.scene import FrameRenderer
from alphaadj_drake.params import CameraParams
from alphaadj_drake.scenarios.schema import BUILTIN_SCENARIOS, ENVIRONMENTS, load_scenario


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--frames", type=int, default=50)
    ap.add_argument("--width", type=int, default=320)
    ap.add_argument("--height", type=int, default=240)
    ap.add_argument("--scenario", default="cluttered", choices=BUILTIN_SCENARIOS)
    args = ap.parse_args()
    scenario = load_scenario(args.scenario)
    camera = CameraParams(width=args.width, height=args.height)
    renderers, build_s = {}, {}
    for env in ENVIRONMENTS:
        t0 = time.perf_counter()
        renderers[env] = FrameRenderer(scenario, env, camera)
        renderers[env].render(scenario.start, 0.0)  # VTK warm-up
        build_s[env] = time.perf_counter() - t0
    # Interleave the environments so that both see the same machine load.
    times = {env: [] for env in ENVIRONMENTS}
    cpu = {env: [] for env in ENVIRONMENTS}
    for k in range(args.frames):
        # Drive along the course so that every frame differs.
        pose = (0.15 * k, 0.3 * ((k % 7) - 3) / 3, 0.02 * ((k % 11) - 5))
        for env, renderer in renderers.items():
            t, c = time.perf_counter(), time.process_time()
            renderer.render(pose, 0.1 * k)
            times[env].append(time.perf_counter() - t)
            cpu[env].append(time.process_time() - c)
    for env, ts in times.items():
        print(f"{env:9s} {args.width}x{args.height}: median {1e3 * statistics.median(ts):.2f} ms"
              f"  (min {1e3 * min(ts):.2f}, max {1e3 * max(ts):.2f}; "
              f"CPU time median {1e3 * statistics.median(cpu[env]):.2f} ms; "
              f"build + first frame {build_s[env]:.2f} s)")

if __name__ == "__main__":
    main()
