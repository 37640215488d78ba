"""Control-loop figures: the CBF-QP step, the whole control step, closed-loop sim speed.

    python3 benchmarks/bench_control.py [--quick]

Prints one table row per figure with its goal. Medians, since shared machines are noisy.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from machine_speed import reference_ms  # noqa: E402


def qp_step(samples: int, n: int = 4):
    rng = np.random.default_rng(0)
    states = []
    for _ in range(samples):
        p = rng.uniform(-1, 1, 2)
        c = p + rng.uniform(1.2, 4.0, (n, 2)) * rng.choice([-1, 1], (n, 2))
        states.append((p, rng.uniform(-0.5, 0.5, 2), c, rng.uniform(-0.2, 0.2, (n, 2)),
                       np.full(n, 0.8), rng.uniform(0.2, 5.0)))
    return time_qp(states, n)


def rollout_qp_states(scenario_name: str = "cluttered"):
    """The QP inputs of every control step of one oracle rollout in the paper's heading mode
    (the closed loop's own states)."""
    import alphaadj_drake.systems.cbf_qp_controller as cbf
    from alphaadj_drake.diagrams.rollout import RolloutConfig, run_rollout
    from alphaadj_drake.params import AlphaAdjParams
    states, solve = [], cbf.solve_cbf_qp

    def recording(qp, p, u_nom, c, v, r, a, box=None, slack_weights=None, escape_box=None):
        states.append(tuple(np.array(x, float) for x in (p, u_nom, c, v, r)) + (float(a),))
        return solve(qp, p, u_nom, c, v, r, a, box, slack_weights, escape_box)
    cbf.solve_cbf_qp = recording
    try:
        params = AlphaAdjParams()
        params.unicycle.mode = "heading"   # the paper's program (no wheel box), as time_qp solves
        run_rollout(RolloutConfig(scenario=scenario_name, risk="oracle", seed=0, params=params))
    finally:
        cbf.solve_cbf_qp = solve
    return states


def time_qp(states, n: int, passes: int = 5):
    """Per pass and state: our QP step and the exact solver (interleaved, same machine load),
    us, as (passes, states) arrays; and per state whether it binds (u_nom is infeasible, so the
    program is solved) and whether a barrier row does (else only the speed limit)."""
    from qp_reference import exact_cbf_qp

    from alphaadj_drake.params import AlphaAdjParams
    from alphaadj_drake.systems.cbf_qp_controller import CbfQp, cbf_constraints, solve_cbf_qp
    qp = CbfQp(n, AlphaAdjParams().cbf.v_max)
    t_qp, t_exact = np.zeros((passes, len(states))), np.zeros((passes, len(states)))
    for k in range(passes):
        for i, (p, u_nom, c, v, r, a) in enumerate(states):
            t0 = time.perf_counter()
            solve_cbf_qp(qp, p, u_nom, c, v, r, a)
            t1 = time.perf_counter()
            A, b = cbf_constraints(p, c, v, r, a)  # both sides build their rows
            exact_cbf_qp(u_nom, A, b, qp.v_max)
            t2 = time.perf_counter()
            t_qp[k, i], t_exact[k, i] = t1 - t0, t2 - t1
    # Where u_nom is infeasible the program is solved; elsewhere u_nom is returned.
    rows = [cbf_constraints(p, c, v, r, a) for p, _, c, v, r, a in states]
    row_binding = np.array([bool(np.any(A @ s[1] < b)) for s, (A, b) in zip(states, rows, strict=True)])
    binding = np.array([np.hypot(*s[1]) > qp.v_max * (1 + 1e-9) for s in states]) | row_binding
    return t_qp * 1e6, t_exact * 1e6, binding, row_binding


def tail(t) -> str:
    """The p99 over states of each state's median over the passes: the code's own tail, with
    the machine's one-off preemptions (which the pooled p99 includes) taken out."""
    return f"{np.percentile(np.median(t, axis=0), 99):.1f} us"


def _control_diagram(unicycle_mode):
    from alphaadj_drake.diagrams.navigation import build_navigation_diagram
    from alphaadj_drake.models.oracle import OracleRiskModel
    from alphaadj_drake.params import AlphaAdjParams
    from alphaadj_drake.scenarios.schema import load_scenario
    params = AlphaAdjParams()
    if unicycle_mode is not None:
        params.unicycle.mode = unicycle_mode
    return build_navigation_diagram(load_scenario("cluttered"), "alphaadj", OracleRiskModel(),
                                    params), params


def _time_command(h, states):
    """us per Eval of the command port (cap + fusion + QP + unicycle and the geometry they
    read) at each (t, pose, velocity)."""
    ctx = h.diagram.CreateDefaultContext()
    robot_ctx = h.robot.GetMyMutableContextFromRoot(ctx)
    port = h.output("command")
    times = []
    for t, pose, velocity in states:
        ctx.SetTime(t)
        h.robot.set_pose(robot_ctx, pose, velocity)
        t0 = time.perf_counter()
        port.Eval(ctx)
        times.append(time.perf_counter() - t0)
    h.estimator.close()
    return np.array(times) * 1e6


def control_step(samples: int, unicycle_mode: str | None = None):
    """The whole control step at random poses and speeds (t = 0), in ``unicycle_mode``
    (default: the params' default)."""
    h, _ = _control_diagram(unicycle_mode)
    rng = np.random.default_rng(1)
    states = [(0.0, [rng.uniform(0, 9), rng.uniform(-1, 1), rng.uniform(-1, 1)],
               [rng.uniform(0, 0.5), 0.0]) for _ in range(samples)]
    return _time_command(h, states)


def control_step_closed_loop(unicycle_mode: str | None = None, steps: int = 1500):
    """The whole control step inside a simulation of cluttered (oracle, as written), at each
    of ``steps`` steps, from the loop's own pose, velocity, obstacles and estimator state.
    The step's own publish has evaluated the command already; setting the time again
    invalidates everything that depends on it (the obstacles, the staleness, so the caps,
    the fusion, the QP and the unicycle), and the Eval computes them afresh."""
    from pydrake.systems.analysis import Simulator

    from alphaadj_drake.params import CONTROL_DT
    h, _ = _control_diagram(unicycle_mode)
    simulator = Simulator(h.diagram)
    simulator.Initialize()
    ctx = simulator.get_context()
    port = h.output("command")
    times = []
    for k in range(1, steps + 1):
        simulator.AdvanceTo(k * CONTROL_DT)
        ctx.SetTime(ctx.get_time())   # the step's publish already cached it: invalidate
        t0 = time.perf_counter()
        port.Eval(ctx)
        times.append(time.perf_counter() - t0)
    h.estimator.close()
    return np.array(times) * 1e6


def closed_loop(risk: str, env: str, repeats: int):
    from alphaadj_drake.diagrams.rollout import RolloutConfig, run_rollout
    from alphaadj_drake.scenarios.schema import load_scenario
    scenario = load_scenario("cluttered")
    scenario.goal = [60.0, 0.0]  # never reached: every run is the full 1800 steps (30 s)
    factors, refs = [], []
    for seed in range(repeats):
        refs.append(reference_ms())
        r = run_rollout(RolloutConfig(scenario=scenario, env=env, risk=risk, seed=seed))
        factors.append(r.metrics["realtime_factor"])
    return np.array(factors), np.array(refs)


def _spread(values, unit: str = "x") -> str:
    return f"{np.min(values):.1f}-{np.max(values):.1f}{' ' if unit != 'x' else ''}{unit}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="fewer samples")
    ap.add_argument("--skip-camera", action="store_true", help="skip the embedded-camera run")
    args = ap.parse_args(argv)
    samples = 500 if args.quick else 5000
    rows = []
    ref_qp = reference_ms()
    qp, exact, binding, row_binding = qp_step(samples)
    passes = len(qp)
    rows.append((f"CBF-QP step, 4 obstacles, median / p99 ({passes} passes pooled)",
                 f"{np.median(qp):.1f} / {np.percentile(qp, 99):.1f} us", "<= 60 / 150 us",
                 f"p99 of per-state medians {tail(qp)}; "
                 f"{np.median(qp) / np.median(exact):.2f}x the exact 2-D solver "
                 f"({np.median(exact):.1f} us); {100 * binding.mean():.0f}% of states bind "
                 f"({100 * row_binding.mean():.1f}% on a barrier, the rest on the speed limit "
                 f"only); machine ref {ref_qp:.1f} ms"))
    qb, eb = qp[:, binding], exact[:, binding]
    rows.append(("  of which binding (Clarabel solves), median / p99",
                 f"{np.median(qb):.1f} / {np.percentile(qb, 99):.1f} us", "",
                 f"p99 of per-state medians {tail(qb)}; "
                 f"{np.median(qb) / np.median(eb):.2f}x the exact solver on the same states"))
    states = rollout_qp_states()
    qr, er, br, rbr = time_qp(states, len(states[0][4]))
    rows.append((f"  same, the {len(states)} states of a cluttered rollout, median / p99",
                 f"{np.median(qr):.1f} / {np.percentile(qr, 99):.1f} us", "",
                 f"p99 of per-state medians {tail(qr)}; "
                 f"{np.median(qr) / np.median(er):.2f}x the exact solver; "
                 f"{100 * br.mean():.0f}% bind ({100 * rbr.mean():.0f}% on a barrier)"))
    ref_step = reference_ms()
    from alphaadj_drake.params import AlphaAdjParams
    default_mode = AlphaAdjParams().unicycle.mode
    step = control_step(samples // 5)
    rows.append((f"whole control step, default unicycle.mode {default_mode}, random states, "
                 "median", f"{np.median(step):.1f} us", "<= 150 us",
                 f"p99 {np.percentile(step, 99):.1f} us; random poses and speeds (most need a "
                 f"solve: the wheel box rarely holds u_nom there); machine ref {ref_step:.1f} ms"))
    step = control_step_closed_loop()
    rows.append(("  same, inside a simulation of cluttered (oracle), 1500 steps, median",
                 f"{np.median(step):.1f} us", "<= 150 us",
                 f"p99 {np.percentile(step, 99):.1f} us over {len(step)} steps"))
    for mode, what in (("heading", "the paper's conversion, no wheel box"),
                       ("heading_safe", "the paper's QP plus the v bounds; random poses, often "
                                        "inside an obstacle: most rows conflict there")):
        step = control_step(samples // 5, mode)
        loop = control_step_closed_loop(mode)
        rows.append((f"  same, unicycle.mode {mode}, random / in-simulation states, median",
                     f"{np.median(step):.1f} / {np.median(loop):.1f} us", "",
                     f"p99 {np.percentile(step, 99):.1f} / {np.percentile(loop, 99):.1f} us; "
                     + what))
    rt, ref = closed_loop("oracle", "toy", 2 if args.quick else 5)
    rows.append(("closed-loop sim, no camera", f"{np.median(rt):.1f}x real time", ">= 80x",
                 f"cluttered, oracle risk, 1800 steps; runs {_spread(rt)}; "
                 f"machine ref {_spread(ref, 'ms')}"))
    if not args.skip_camera:
        from alphaadj_drake.models.embedded import EmbeddedRiskModel
        size = "x".join(map(str, EmbeddedRiskModel.image_size))
        for env in ("toy", "warehouse"):
            rt, ref = closed_loop("embedded", env, 1 if args.quick else 3)
            rows.append((f"closed-loop sim, frame/30 steps, embedded, modeled ({env})",
                         f"{np.median(rt):.1f}x real time", ">= 30x",
                         f"frames rendered in the loop at the backend size ({size}); "
                         f"runs {_spread(rt)}; machine ref {_spread(ref, 'ms')}"))
    print(f"machine: {os.cpu_count()} CPUs, {os.uname().machine}; 1 process; 'machine ref' is "
          "benchmarks/machine_speed.py timed just before (higher = slower machine then)")
    print("| figure | measured | goal | reference |")
    print("| --- | --- | --- | --- |")
    for row in rows:
        print("| " + " | ".join(row) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
