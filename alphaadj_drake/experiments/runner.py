"""Batch runner: one rollout per job, run on a process pool or on Ray, resumable.

A job is the tuple (env, scenario, method, risk, latency, seed). Each finished
job appends one row to ``results.csv`` (flushed at once), so an interrupted
batch resumes by skipping the keys already in the file. Rollouts are
deterministic given their config, so both executors give the same rows, up to
the wall-clock columns in :data:`WALL_CLOCK_COLUMNS`.

Selected jobs also keep their per-step trajectory (and, if asked, the camera
frames) in ``runs/<slug>.npz`` for the figures.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses as dc
import fcntl
import functools
import hashlib
import importlib
import json
import os
import re
import time
import traceback
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import Optional

import numpy as np

from alphaadj_drake.diagrams.metrics import WALL_CLOCK_FIELDS, fields_of_type, metric_fields
from alphaadj_drake.experiments.pool import WORKER_DIED, map_unordered
from alphaadj_drake.params import AlphaAdjParams

DEFAULT_ROLLOUT = "alphaadj_drake.diagrams.rollout:run_rollout"
RESULTS_FILE = "results.csv"
RUNS_DIR = "runs"

KEY_COLUMNS = ("env", "scenario", "method", "risk", "latency", "seed")
# results.csv: the job's key, RolloutMetrics' fields (minus those the key holds), then ours.
METRIC_COLUMNS = tuple(f for f in metric_fields()
                       if f not in ("scenario", "env", "method", "latency", "seed"))
EXTRA_COLUMNS = ("params_sha", "error")
COLUMNS = KEY_COLUMNS + METRIC_COLUMNS + EXTRA_COLUMNS
# Measured on the host's clock: they differ between otherwise identical runs.
WALL_CLOCK_COLUMNS = WALL_CLOCK_FIELDS
DETERMINISTIC_COLUMNS = tuple(c for c in COLUMNS if c not in WALL_CLOCK_COLUMNS)

_INT_COLUMNS = {"seed"} | fields_of_type(int)
_BOOL_COLUMNS = fields_of_type(bool)
_STR_COLUMNS = set(KEY_COLUMNS) - {"seed"} | fields_of_type(str) | {
    "params_sha", "error", "vlm_errors"}   # vlm_errors: a JSON object in one cell
EXECUTORS = ("process", "ray")


@dc.dataclass(frozen=True, order=True)
class Job:
    """One rollout's identity; also its key in results.csv."""

    env: str
    scenario: str
    method: str
    risk: str
    latency: str
    seed: int

    def key(self) -> tuple:
        return (self.env, self.scenario, self.method, self.risk, self.latency, int(self.seed))

    def slug(self) -> str:
        """A file-name-safe, unique name for this job's artifacts."""
        text = "__".join(str(k) for k in self.key())
        digest = hashlib.sha1(text.encode()).hexdigest()[:8]
        readable = re.sub(r"[^A-Za-z0-9._-]+", "-", "__".join(
            [self.env, Path(self.scenario).stem, self.method, self.risk, self.latency,
             f"s{self.seed}"]))
        return f"{readable}_{digest}"


@dc.dataclass(frozen=True)
class Task:
    """A job plus what to keep besides its row (not part of the key)."""

    job: Job
    save_trajectory: bool = False
    record_frames: bool = False


def make_jobs(envs: Iterable[str], scenarios: Iterable[str], methods: Iterable[str],
              risks: Iterable[str], latencies: Iterable[str], seeds: Iterable[int]) -> list[Job]:
    """The full product, in a stable order (risk, latency, env, scenario, method, seed)."""
    envs, scenarios, methods = list(envs), list(scenarios), list(methods)
    latencies, seeds = list(latencies), [int(s) for s in seeds]
    return [Job(e, sc, m, r, la, s) for r in risks for la in latencies for e in envs
            for sc in scenarios for m in methods for s in seeds]


def params_sha(params: AlphaAdjParams) -> str:
    """A short fingerprint of the parameters; rows made with other params are not reused."""
    text = json.dumps(dc.asdict(params), sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def row_key(row: dict) -> tuple:
    return tuple(int(row[c]) if c == "seed" else row[c] for c in KEY_COLUMNS)


# ------------------------------------------------------------------ one job

def _load_rollout(path: str):
    """(run_rollout, RolloutConfig) from 'module:function'; the config class lives beside it."""
    module_name, _, name = path.partition(":")
    if not module_name or not name:
        raise ValueError(f"rollout must be 'module:function', got {path!r}")
    module = importlib.import_module(module_name)
    return getattr(module, name), module.RolloutConfig


def error_row(job: Job, message: str, sha: str) -> dict:
    row = dict.fromkeys(COLUMNS)
    row.update(zip(KEY_COLUMNS, job.key(), strict=True))
    row.update(success=False, outcome="error", params_sha=sha, error=message or "unknown error")
    return row


def run_task(task: Task, params: AlphaAdjParams, artifact_dir: Optional[str],
             rollout: str = DEFAULT_ROLLOUT) -> dict:
    """Run one rollout and return its row. Never raises: failures become error rows."""
    job, sha = task.job, params_sha(params)
    t0 = time.perf_counter()
    try:
        run_rollout, RolloutConfig = _load_rollout(rollout)
        config = RolloutConfig(scenario=job.scenario, env=job.env, method=job.method,
                               risk=job.risk, latency=job.latency, seed=int(job.seed),
                               params=params, record_frames=task.record_frames)
        result = run_rollout(config)
        if artifact_dir is not None and (task.save_trajectory or task.record_frames):
            save_artifact(Path(artifact_dir) / f"{job.slug()}.npz", result)
    except Exception as e:  # a failed rollout must not stop the batch
        tb = traceback.format_exc(limit=3).strip().splitlines()
        return error_row(job, f"{type(e).__name__}: {e} [{tb[-2].strip() if len(tb) > 1 else ''}]",
                         sha)
    row = dict.fromkeys(COLUMNS)
    row.update(flatten_metrics(result.metrics))
    row.update(zip(KEY_COLUMNS, job.key(), strict=True))
    if row["wall_time_s"] is None:
        row["wall_time_s"] = time.perf_counter() - t0
    row.update(params_sha=sha, error=None)
    return row


def flatten_metrics(metrics: dict) -> dict:
    """The metric columns of a rollout's metrics (vlm_errors as one JSON cell)."""
    m = dict(metrics)
    if isinstance(m.get("vlm_errors"), dict):
        m["vlm_errors"] = json.dumps(m["vlm_errors"], sort_keys=True) if m["vlm_errors"] else None
    return {k: m.get(k) for k in METRIC_COLUMNS}


def save_artifact(path: Path, result) -> None:
    """Trajectory arrays, the scenario actually run (YAML) and any frames, atomically."""
    from pydrake.common.yaml import yaml_dump_typed
    arrays = {f"traj_{k}": np.asarray(v) for k, v in result.trajectory.items()}
    arrays["scenario_yaml"] = np.array(yaml_dump_typed(result.scenario))
    frames = list(getattr(result, "frames", None) or [])
    if frames:
        arrays["frames_t"] = np.array([float(f[0]) for f in frames])
        arrays["frames_rgb"] = np.stack([np.asarray(f[1], dtype=np.uint8) for f in frames])
        arrays["frames_risk"] = np.array(
            [np.nan if f[2] is None else float(f[2]) for f in frames])
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.npz")
    with open(tmp, "wb") as f:
        np.savez_compressed(f, **arrays)
    os.replace(tmp, path)


def load_artifact(path: Path) -> dict:
    """The inverse of :func:`save_artifact`: trajectory, scenario and frames."""
    from pydrake.common.yaml import yaml_load_typed

    from alphaadj_drake.scenarios.schema import Scenario
    with np.load(path, allow_pickle=False) as z:
        traj = {k[5:]: z[k] for k in z.files if k.startswith("traj_")}
        scenario = yaml_load_typed(schema=Scenario, data=str(z["scenario_yaml"]))
        frames = []
        if "frames_t" in z.files:
            frames = [(float(t), rgb, None if np.isnan(r) else float(r))
                      for t, rgb, r in zip(z["frames_t"], z["frames_rgb"], z["frames_risk"], strict=True)]
    return {"trajectory": traj, "scenario": scenario, "frames": frames}


# --------------------------------------------------------------- results.csv

def _format(value) -> str:
    if value is None:
        return ""
    if isinstance(value, (bool, np.bool_)):
        return "True" if value else "False"
    if isinstance(value, (float, np.floating)):
        return repr(float(value))
    return str(value)


def _parse(column: str, text: str):
    if text == "":
        return None
    if column in _BOOL_COLUMNS:
        return text == "True"
    if column in _INT_COLUMNS:
        return int(float(text))
    if column in _STR_COLUMNS:
        return text
    return float(text)


def read_results(path: Path) -> list[dict]:
    """Every complete row of a results.csv, typed; [] if it does not exist."""
    path = Path(path)
    if not path.is_file():
        return []
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        if reader.fieldnames is None:
            return []
        missing = [c for c in KEY_COLUMNS if c not in reader.fieldnames]
        if missing:
            raise ValueError(f"{path} is not a results file: it lacks columns {missing}")
        rows = []
        for raw in reader:
            if None in raw.values() or None in raw:  # a truncated or overlong line
                continue
            rows.append({c: _parse(c, raw.get(c, "")) for c in reader.fieldnames})
    return rows


def latest_rows(rows: Iterable[dict], sha: Optional[str] = None) -> dict[tuple, dict]:
    """One row per key: the last finished one, else the last error (optionally one params sha)."""
    best: dict[tuple, dict] = {}
    for row in rows:
        if sha is not None and row.get("params_sha") != sha:
            continue
        k = row_key(row)
        if row.get("error") is None or k not in best or best[k].get("error") is not None:
            best[k] = row
    return best


class ResultsWriter:
    """Appends rows to results.csv, one flushed line per row."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fresh = not self.path.is_file() or self.path.stat().st_size == 0
        if not fresh:
            self._check_header()
            self._drop_partial_last_line()
        self._file = open(self.path, "a", newline="")
        self._writer = csv.DictWriter(self._file, fieldnames=COLUMNS, extrasaction="ignore")
        if fresh:
            self._writer.writeheader()
            self._flush()

    def _check_header(self) -> None:
        with open(self.path, newline="") as f:
            header = next(csv.reader(f), [])
        if tuple(header) != COLUMNS:
            missing = [c for c in COLUMNS if c not in header]
            extra = [c for c in header if c not in COLUMNS]
            differs = (f"it lacks {missing}" if missing else "") + \
                (" and " if missing and extra else "") + (f"it has extra {extra}" if extra else "")
            raise ValueError(
                f"{self.path} was written by another version: "
                f"{differs or 'its columns are in another order'}; "
                "use a fresh --out folder (or move the old results.csv away)")

    def _drop_partial_last_line(self) -> None:
        with open(self.path, "rb+") as f:
            data = f.read()
            if data and not data.endswith(b"\n"):
                f.truncate(data.rfind(b"\n") + 1)

    def _flush(self) -> None:
        self._file.flush()
        os.fsync(self._file.fileno())

    def append(self, row: dict) -> None:
        self._writer.writerow({c: _format(row.get(c)) for c in COLUMNS})
        self._flush()

    def close(self) -> None:
        self._file.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


# ----------------------------------------------------------------- executors

def _run_inline(tasks, params, artifact_dir, rollout) -> Iterator[tuple[Task, dict]]:
    for task in tasks:
        yield task, run_task(task, params, artifact_dir, rollout)


def _run_process_pool(tasks, params, artifact_dir, rollout, jobs) -> Iterator[tuple[Task, dict]]:
    """The shared spawn-context pool (experiments/pool.py); a task whose worker died twice,
    or whose row did not come back, becomes an error row."""
    sha = params_sha(params)
    run = functools.partial(run_task, params=params, artifact_dir=artifact_dir, rollout=rollout)
    for task, row, error in map_unordered(run, tasks, jobs=jobs):
        yield task, (row if error is None else
                     error_row(task.job, str(error) if str(error) == WORKER_DIED
                               else f"{type(error).__name__}: {error}", sha))


def ray_runtime_env() -> dict:
    """Lets local Ray workers import this package without installing it."""
    root = str(Path(__file__).resolve().parents[2])
    path = os.pathsep.join(p for p in (root, os.environ.get("PYTHONPATH", "")) if p)
    return {"env_vars": {"PYTHONPATH": path, "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1"}}


def _run_ray(tasks, params, artifact_dir, rollout, jobs,
             address: Optional[str]) -> Iterator[tuple[Task, dict]]:
    """Ray tasks + ray.wait. Uses a running Ray (or ``address``); else starts a local one."""
    import ray
    started = False
    if not ray.is_initialized():
        kwargs = dict(include_dashboard=False, runtime_env=ray_runtime_env(),
                      log_to_driver=False)
        if address:
            ray.init(address=address, **kwargs)
        else:
            ray.init(num_cpus=jobs, **kwargs)
        started = True
    sha = params_sha(params)
    try:
        remote_run = ray.remote(num_cpus=1, max_retries=1)(run_task)
        params_ref = ray.put(params)
        refs = {remote_run.remote(t, params_ref, artifact_dir, rollout): t for t in tasks}
        while refs:
            done, _ = ray.wait(list(refs), num_returns=1)
            for ref in done:
                task = refs.pop(ref)
                try:
                    row = ray.get(ref)
                except Exception as e:  # RayTaskError, WorkerCrashedError, ...
                    row = error_row(task.job, f"{type(e).__name__}: {e}", sha)
                yield task, row
    finally:
        if started:
            ray.shutdown()


# -------------------------------------------------------------------- batch

@dc.dataclass
class BatchSummary:
    total: int
    skipped: int
    ran: int
    errors: int
    wall_s: float
    error_messages: list = dc.field(default_factory=list)

    def merged(self, other: BatchSummary) -> BatchSummary:
        """The two batches' counts, times and messages added up."""
        return BatchSummary(**{f.name: getattr(self, f.name) + getattr(other, f.name)
                               for f in dc.fields(self)})


@contextlib.contextmanager
def _exclusive(out_dir: Path):
    """One batch at a time per folder: a second one would interleave rows with the first."""
    with open(out_dir / ".lock", "w") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            raise ValueError(f"another batch is writing to {out_dir}; wait for it to finish "
                             "or use another --out") from None
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def merge_tasks(tasks: Iterable[Task]) -> list[Task]:
    """One task per job, in first-seen order, keeping every artifact any of them asked for."""
    merged: dict[tuple, Task] = {}
    for t in tasks:
        old = merged.get(t.job.key())
        if old is not None:
            t = Task(t.job, old.save_trajectory or t.save_trajectory,
                     old.record_frames or t.record_frames)
        merged[t.job.key()] = t
    return list(merged.values())


def pending_tasks(tasks: Sequence[Task], out_dir: Path, sha: str) -> list[Task]:
    """Tasks whose row (and artifact, when one is wanted) is not yet in ``out_dir``."""
    done = {k for k, row in latest_rows(read_results(Path(out_dir) / RESULTS_FILE), sha).items()
            if row.get("error") is None}
    runs = Path(out_dir) / RUNS_DIR
    todo = []
    for t in tasks:
        needs_file = t.save_trajectory or t.record_frames
        if t.job.key() in done and (not needs_file or (runs / f"{t.job.slug()}.npz").is_file()):
            continue
        todo.append(t)
    return todo


def run_batch(tasks: Sequence[Task], out_dir, *, params: Optional[AlphaAdjParams] = None,
              jobs: Optional[int] = None, executor: str = "process",
              ray_address: Optional[str] = None, progress: bool = True,
              rollout: str = DEFAULT_ROLLOUT) -> BatchSummary:
    """Run the tasks not yet done in ``out_dir``; append each row to results.csv as it ends."""
    if executor not in EXECUTORS:
        raise ValueError(f"executor must be one of {EXECUTORS}, got {executor!r}")
    jobs = int(jobs or os.cpu_count() or 1)
    if jobs < 1:
        raise ValueError(f"jobs must be >= 1, got {jobs}")
    params = params or AlphaAdjParams()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    unique = merge_tasks(tasks)
    todo = pending_tasks(unique, out_dir, params_sha(params))
    summary = BatchSummary(total=len(unique), skipped=len(unique) - len(todo), ran=0, errors=0,
                           wall_s=0.0)
    if not todo:
        return summary
    artifact_dir = str(out_dir / RUNS_DIR)
    if executor == "ray":
        stream = _run_ray(todo, params, artifact_dir, rollout, jobs, ray_address)
    elif jobs == 1:
        stream = _run_inline(todo, params, artifact_dir, rollout)
    else:
        stream = _run_process_pool(todo, params, artifact_dir, rollout, jobs)
    from tqdm import tqdm
    t0 = time.perf_counter()
    with _exclusive(out_dir), ResultsWriter(out_dir / RESULTS_FILE) as writer, \
            tqdm(total=summary.total, initial=summary.skipped, unit="rollout",
                 desc=f"rollouts ({executor}, {jobs} jobs)", disable=not progress,
                 smoothing=0.1, dynamic_ncols=True) as bar:
        for _task, row in stream:
            writer.append(row)
            summary.ran += 1
            if row.get("error") is not None:
                summary.errors += 1
                summary.error_messages.append(f"{row_key(row)}: {row['error']}")
            bar.update(1)
            bar.set_postfix(errors=summary.errors, refresh=False)
    summary.wall_s = time.perf_counter() - t0
    return summary
