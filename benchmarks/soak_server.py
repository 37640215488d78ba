"""Load/soak: N concurrent clients for T seconds against the risk service with the tiny LLaVA.

    python3 benchmarks/soak_server.py --clients 32 --seconds 60

Starts ``python -m alphaadj_drake.models.server --backend tiny`` as its own process on a free
loopback port (so the clients do not share its interpreter), then runs ``--clients`` threads
that each send one 320x240 frame after another through ``HttpRiskModel`` until the time is up.
Every request must be answered (the server queues, one model call at a time) and none lost.
Prints sent / answered / failed / lost, p50 / p99 / max latency, throughput, and the server's
own ``/health`` counters, which must match. Exit code 1 if any request went unanswered.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import urllib.request

os.environ.setdefault("HF_HUB_OFFLINE", "1")

from alphaadj_drake.experiments.faults import soak  # noqa: E402


def start_tiny_server(mode: str, threads: int):
    """(process, url): the tiny-LLaVA service on 127.0.0.1, any free port."""
    env = dict(os.environ, HF_HUB_OFFLINE="1", OMP_NUM_THREADS=str(threads))
    cmd = [sys.executable, "-m", "alphaadj_drake.models.server", "--backend", "tiny",
           "--mode", mode, "--host", "127.0.0.1", "--port", "0", "--torch-threads", str(threads)]
    log = tempfile.TemporaryFile()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=log, env=env, text=True)
    found = {}

    def read_banner():
        for line in proc.stdout:
            if "risk service on " in line:
                found["url"] = line.split("risk service on ", 1)[1].split()[0]
                return

    reader = threading.Thread(target=read_banner, daemon=True)
    reader.start()
    reader.join(timeout=180)
    if "url" not in found:
        proc.kill()
        log.seek(0)
        sys.exit(f"server did not start:\n{log.read().decode(errors='replace')[-3000:]}")
    return proc, found["url"]


def health(url: str) -> dict:
    with urllib.request.urlopen(f"{url}/health", timeout=30) as resp:
        return json.loads(resp.read())


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--clients", type=int, default=32)
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--mode", choices=["score", "generate"], default="score",
                        help="the tiny model's mode (score: one forward pass)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads in the server")
    parser.add_argument("--url", default=None, help="soak a running server instead")
    args = parser.parse_args(argv)
    if args.clients < 1 or args.seconds <= 0:
        parser.error("--clients must be >= 1 and --seconds > 0")

    proc = None
    url = args.url
    if url is None:
        proc, url = start_tiny_server(args.mode, args.threads)
    try:
        before = health(url)
        print(f"soaking {url} (model {before['model']}, mode {before.get('mode')}): "
              f"{args.clients} clients x {args.seconds:g} s", flush=True)
        report = soak(url, clients=args.clients, seconds=args.seconds)
        after = health(url)
    finally:
        if proc is not None:
            proc.terminate()
            proc.wait(timeout=30)
    served = after["served"] - before["served"]
    failed = after["failed"] - before["failed"]
    print(report.summary())
    print(f"server /health: served {served}, failed {failed}, pending {after['pending']} "
          f"(client counted {report.answered} answered)")
    ok = report.lost == 0 and report.failed == 0 and served == report.answered
    print("every request answered, none lost" if ok else "REQUESTS WENT UNANSWERED")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
