"""The fault matrix: 6 risk-service faults x the 4 scenarios, AlphaAdj, one fixed seed per cell.

The risk comes over HTTP (``HttpRiskModel``) from the project's service wrapping the embedded
vision model (or an image-based stand-in if its weights will not load: the script says so),
with one fault injected per row (see ``alphaadj_drake.experiments.fault_matrix``). Latency is
``modeled`` (deterministic); ``--wall`` adds one real-time cell where the server is killed
4 s into the run (about 20 s).

    python3 benchmarks/fault_matrix.py [--env warehouse] [--wall] [--faults down slow ...]
        [--params FILE]

Prints a Markdown table (fault x scenario: outcome, min margin, stale fraction, hard-cap
fraction, VLM valid/invalid, client errors, the checks) and exits 1 if any cell fails.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

from alphaadj_drake.cli.common import load_params  # noqa: E402
from alphaadj_drake.experiments.fault_matrix import (  # noqa: E402
    fault_params,
    format_fault_table,
    load_vision_model,
    run_fault_cell,
    run_fault_matrix,
)
from alphaadj_drake.experiments.fault_server import FAULTS  # noqa: E402
from alphaadj_drake.scenarios.schema import BUILTIN_SCENARIOS, ENVIRONMENTS  # noqa: E402


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--env", choices=ENVIRONMENTS, default="warehouse")
    parser.add_argument("--faults", nargs="+", choices=list(FAULTS), default=list(FAULTS))
    parser.add_argument("--scenarios", nargs="+", choices=BUILTIN_SCENARIOS,
                        default=list(BUILTIN_SCENARIOS))
    parser.add_argument("--client-timeout", type=float, default=None, metavar="S",
                        help="HttpRiskModel timeout, below the block's 2.0 s wait "
                             "(default 0.5 s; 0.25 s for 'slow')")
    parser.add_argument("--wall", action="store_true",
                        help="add one wall-mode cell: killed 4 s in, frontal scenario")
    parser.add_argument("--params", default=None, metavar="FILE",
                        help="YAML overrides of AlphaAdjParams, as for alphaadj run, for every "
                             "cell (latency.timeout_s stays the matrix's 2.0 s)")
    args = parser.parse_args(argv)
    try:
        loaded = load_params(args.params)
    except ValueError as e:
        parser.error(str(e))
    params = fault_params(base=loaded)
    if loaded.latency.timeout_s != params.latency.timeout_s:
        print(f"--params: latency.timeout_s {loaded.latency.timeout_s} in the file is replaced "
              f"by the matrix's {params.latency.timeout_s} s (the faults are timed against it)")

    model, note = load_vision_model()
    print(f"vision model behind the server: {note}; env {args.env}; params "
          f"{args.params or 'defaults'}; latency modeled "
          f"(block waits <= 2.0 s, client timeout {args.client_timeout or '0.5 (slow: 0.25)'} s)", flush=True)
    started = time.perf_counter()

    def progress(cell):
        print(f"  {cell.fault:9s} {cell.scenario:16s} {cell.outcome:9s} "
              f"{'ok' if cell.passed else 'FAIL'} ({cell.wall_s:.1f} s)", file=sys.stderr,
              flush=True)

    cells = run_fault_matrix(model, args.faults, args.scenarios, env=args.env,
                             client_timeout_s=args.client_timeout, progress=progress,
                             params=params)
    if args.wall:
        cell = run_fault_cell("killed", "frontal", model, env=args.env, latency="wall",
                              kill_after_s=4.0, client_timeout_s=args.client_timeout,
                              params=params)
        progress(cell)
        cells.append(cell)
    model.close()
    print(format_fault_table(cells))
    failed = [c for c in cells if not c.passed]
    print(f"\n{len(cells) - len(failed)}/{len(cells)} cells pass; "
          f"{sum(c.outcome == 'collision' for c in cells)} collisions; "
          f"{time.perf_counter() - started:.0f} s")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
