"""Control-loop timing in wall mode against the tiny LLaVA over HTTP.

    python3 benchmarks/bench_wall_loop.py [--seconds 30] [--url http://127.0.0.1:PORT]

Starts `alphaadj serve --backend tiny` in a separate process (unless --url is given),
paces the simulator at real time and prints the achieved control rate and the worst lag
of a control step behind its real-time deadline while requests are in flight.
Goal: 60.0 Hz with at most 5 ms of lag.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import urllib.request

import numpy as np
from tiny_server import start_tiny_server


def wait_healthy(url: str, timeout_s: float = 120.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            with urllib.request.urlopen(f"{url}/health", timeout=1.0) as r:
                if r.status == 200:
                    return
        except OSError:
            time.sleep(0.5)
    raise RuntimeError(f"server at {url} did not become healthy in {timeout_s} s")


def run(url: str, seconds: float, env: str) -> dict:
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import EventStatus

    from alphaadj_drake.diagrams.navigation import build_navigation_diagram
    from alphaadj_drake.models.http_client import HttpRiskModel
    from alphaadj_drake.params import CONTROL_DT, AlphaAdjParams
    from alphaadj_drake.scenarios.schema import load_scenario

    scenario = load_scenario("cluttered")
    scenario.goal = [60.0, 0.0]  # run the whole time
    scenario.max_steps = int(round(seconds / CONTROL_DT))
    params = AlphaAdjParams()
    params.latency.mode = "wall"
    model = HttpRiskModel(url, timeout_s=2.0)
    h = build_navigation_diagram(scenario, "alphaadj", model, params, env=env)
    simulator = Simulator(h.diagram)
    lags, inner = [], h.monitor.simulator_monitor()
    t0 = [None]

    def monitor(root_context):
        now = time.perf_counter()
        t = root_context.get_time()
        if t0[0] is None:
            t0[0] = now - t
        lags.append((now - t0[0]) - t)
        return inner(root_context) if h.monitor.outcome is not None else EventStatus.Succeeded()

    simulator.set_monitor(monitor)
    simulator.set_target_realtime_rate(1.0)
    h.warm_up(simulator.get_mutable_context())
    simulator.Initialize()
    simulator.ResetStatistics()
    start = time.perf_counter()
    simulator.AdvanceTo(scenario.max_steps * CONTROL_DT)
    wall = time.perf_counter() - start
    counters = h.estimator.counters(h.estimator.GetMyContextFromRoot(simulator.get_context()))
    h.estimator.close()
    model.close()
    steps = h.monitor.trajectory()["t"].size - 1
    lags = np.array(lags[1:])
    return {"steps": steps, "wall_s": wall, "rate_hz": steps / wall,
            "lag_max_ms": 1000 * float(np.max(lags)), "lag_p99_ms": 1000 * float(np.percentile(lags, 99)),
            "requests": counters.requests, "valid": counters.valid, "invalid": counters.invalid,
            "latency_p50_ms": float(np.median(h.estimator.latencies_ms)) if h.estimator.latencies_ms else None}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--url", default=None, help="use a running server instead of starting one")
    ap.add_argument("--mode", default="score", choices=("score", "generate"),
                    help="the tiny model's mode (random weights write no JSON in generate)")
    ap.add_argument("--env", default="toy", choices=("toy", "warehouse"))
    args = ap.parse_args(argv)
    server, url = (None, args.url) if args.url else start_tiny_server(args.mode, 1)
    try:
        wait_healthy(url)
        r = run(url, args.seconds, args.env)
    finally:
        if server is not None:
            server.terminate()
            server.wait(timeout=10)
    print(f"machine: {os.cpu_count()} CPUs, load {os.getloadavg()[0]:.1f}; server: tiny LLaVA "
          f"({args.mode}) over HTTP at {url}; env {args.env}")
    print("| figure | measured | goal |")
    print("| --- | --- | --- |")
    print(f"| control rate in wall mode | {r['rate_hz']:.2f} Hz over {r['wall_s']:.1f} s | 60.0 Hz |")
    print(f"| worst step lag (p99) | {r['lag_max_ms']:.2f} ms ({r['lag_p99_ms']:.2f} ms) | <= 5 ms |")
    print(f"| VLM requests valid/invalid | {r['valid']}/{r['invalid']} of {r['requests']}, "
          f"p50 {r['latency_p50_ms']} ms | |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
