"""Embedded risk model: per-frame inference time on ONE CPU thread, and the weights file size.

    python benchmarks/bench_embedded.py [--frames 500] [--weights FILE]

Times EmbeddedRiskModel.estimate (downsampling included) on rendered 320x240 frames of the
paper's scenarios in both environments; prints median, p95 and max in ms.
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--frames", type=int, default=500)
    ap.add_argument("--weights", default=None, help="default: the shipped weights")
    args = ap.parse_args()

    from alphaadj_drake.diagrams.scene import FrameRenderer
    from alphaadj_drake.models.base import RiskQuery
    from alphaadj_drake.models.embedded import EmbeddedRiskModel
    from alphaadj_drake.scenarios.schema import ENVIRONMENTS, load_scenario

    t0 = time.perf_counter()
    model = EmbeddedRiskModel.load(args.weights, num_threads=1)
    load_ms = 1e3 * (time.perf_counter() - t0)
    size = model.path.stat().st_size
    print(f"weights {model.path}: {size} bytes ({size / 1024:.0f} KiB), loaded in {load_ms:.1f} ms")

    frames = []
    for env in ENVIRONMENTS:
        renderer = FrameRenderer(load_scenario("cluttered"), env)
        frames += [renderer.render((0.5 * k, 0.1 * (k % 5 - 2), 0.0), 0.0) for k in range(16)]
    queries = [RiskQuery(image=f, h_min=2.0 + k % 7, speed=0.4, t_capture=0.0)
               for k, f in enumerate(frames)]
    for q in queries[:20]:
        model.estimate(q)                       # warm-up
    total, forward = [], []
    for k in range(args.frames):
        t = time.perf_counter()
        result = model.estimate(queries[k % len(queries)])
        total.append(1e3 * (time.perf_counter() - t))
        forward.append(result.latency_ms["forward"])
    total, forward = np.asarray(total), np.asarray(forward)
    h, w = frames[0].shape[:2]
    print(f"estimate, {w}x{h} frame, 1 thread, {args.frames} calls: median {np.median(total):.2f} ms"
          f"  p95 {np.percentile(total, 95):.2f} ms  max {total.max():.2f} ms"
          f"  (network alone: median {np.median(forward):.2f} ms)")


if __name__ == "__main__":
    main()
