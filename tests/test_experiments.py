"""The batch runner, the reproduce command, its tables and its figures."""

from __future__ import annotations

import csv
import dataclasses as dc
import math
import shutil
import statistics
from pathlib import Path

import numpy as np
import pytest

from alphaadj_drake.cli import reproduce as reproduce_cli
from alphaadj_drake.experiments import figures, report, runner

QUICK_ARGS = ["--quick", "--risk", "oracle", "--jobs", "2", "--no-progress"]


def _parse(argv):
    parser = reproduce_cli.argparse.ArgumentParser()
    reproduce_cli.configure_parser(parser)
    return parser.parse_args(argv)


@pytest.fixture(scope="module")
def quick_out(tmp_path_factory):
    """One `reproduce --quick` run shared by the tests below (the slow part of this file)."""
    out = tmp_path_factory.mktemp("quick")
    rc = reproduce_cli.main([*QUICK_ARGS, "--out", str(out)])
    return out, rc


def _csv_rows(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _deterministic(row: dict) -> dict:
    return {c: row[c] for c in runner.DETERMINISTIC_COLUMNS}


# ------------------------------------------------------------------ --quick

def test_quick_writes_every_file_and_one_row_per_planned_job(quick_out):
    out, rc = quick_out
    assert rc == 0
    plan = reproduce_cli.build_plan(_parse([*QUICK_ARGS, "--out", str(out)]))
    expected = ["results.csv", "table.md", "report.md", "topdown_2x4.png", "alpha_sweep.png",
                "risk_examples.png"] + [f"timeline_{s}.png" for s in plan.scenarios]
    for name in expected:
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    for png in out.glob("*.png"):
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", png
    rows = _csv_rows(out / "results.csv")
    keys = [runner.row_key(r) for r in runner.read_results(out / "results.csv")]
    planned = {t.job.key() for t in reproduce_cli.plan_tasks(plan)}
    assert len(keys) == len(set(keys)) == len(planned)
    assert set(keys) == planned
    assert all(r["error"] == "" for r in rows)
    report_text = (out / "report.md").read_text()
    assert "+3.21 m (+18.5%)" in report_text and "+1.27 s (+10.8%)" in report_text
    assert ("PASS" in report_text) or ("DIFFERS" in report_text)


def test_quick_table_matches_recomputation_from_csv(quick_out):
    out, _ = quick_out
    _check_table_against_csv(out)


def test_resume_skips_finished_rows_and_reruns_missing_ones(quick_out, tmp_path):
    src, _ = quick_out
    out = tmp_path / "resume"
    shutil.copytree(src, out)
    plan = reproduce_cli.build_plan(_parse([*QUICK_ARGS, "--out", str(out)]))
    tasks = reproduce_cli.plan_tasks(plan)
    again = runner.run_batch(tasks, out, params=plan.params, jobs=2, progress=False)
    assert again.ran == 0 and again.skipped == len(tasks)

    # Drop two finished rows and leave a half-written line, as a kill mid-write would.
    lines = (out / "results.csv").read_text().splitlines(keepends=True)
    header, body = lines[0], lines[1:]
    dropped = [body[3], body[-1]]
    kept = [ln for ln in body if ln not in dropped]
    (out / "results.csv").write_text(header + "".join(kept) + dropped[0][:25])
    resumed = runner.run_batch(tasks, out, params=plan.params, jobs=2, progress=False)
    assert resumed.ran == 2 and resumed.skipped == len(tasks) - 2 and resumed.errors == 0
    rows = runner.read_results(out / "results.csv")
    assert len(rows) == len(tasks)
    old = {runner.row_key(r): r for r in runner.read_results(src / "results.csv")}
    for r in rows:
        assert _deterministic(r) == _deterministic(old[runner.row_key(r)])


def test_ray_executor_gives_the_process_executors_rows(quick_out, tmp_path):
    ray = pytest.importorskip("ray")
    src, _ = quick_out
    process_rows = {runner.row_key(r): r for r in runner.read_results(src / "results.csv")}
    jobs = [runner.Job("toy", "frontal", "alphaadj", "oracle", "modeled", 0),
            runner.Job("warehouse", "cluttered", "fixed_max", "oracle", "modeled", 0)]
    ray.init(num_cpus=1, include_dashboard=False, runtime_env=runner.ray_runtime_env(),
             log_to_driver=False)
    try:
        summary = runner.run_batch([runner.Task(j) for j in jobs], tmp_path, executor="ray",
                                   jobs=1, progress=False)
    finally:
        ray.shutdown()
    assert summary.ran == 2 and summary.errors == 0
    ray_rows = runner.read_results(tmp_path / "results.csv")
    assert {runner.row_key(r) for r in ray_rows} == {j.key() for j in jobs}
    for r in ray_rows:
        assert _deterministic(r) == _deterministic(process_rows[runner.row_key(r)])


# ------------------------------------------------------------ table numbers

def _table_cells(md: str) -> dict:
    """(section title, scenario label, method label) -> row cells, from table.md."""
    cells, section = {}, None
    for line in md.splitlines():
        if line.startswith("## "):
            section = line[3:]
        elif line.startswith("| ") and not line.startswith("| Scenario") and section:
            parts = [p.strip() for p in line.strip("|").split("|")]
            cells[(section, parts[0], parts[1])] = parts[2:]
    return cells


def _stat_text(values: list[float], runs: int) -> str:
    if not values:
        return "--"
    sd = statistics.stdev(values) if len(values) > 1 else 0.0
    text = f"{statistics.fmean(values):.3f} ± {sd:.3f}"
    return text if len(values) == runs else f"{text} (n={len(values)})"


def _check_table_against_csv(out: Path) -> int:
    """Recompute every table.md cell from results.csv with the csv module alone."""
    groups: dict[tuple, list[dict]] = {}
    for r in _csv_rows(out / "results.csv"):
        if r["error"] or r["method"].startswith("fixed:"):
            continue
        groups.setdefault((r["risk"], r["latency"], r["env"], r["scenario"], r["method"]),
                          []).append(r)
    table = _table_cells((out / "table.md").read_text())
    assert groups, "no rows"
    for (risk, latency, env, sc, method), rs in groups.items():
        risk_label = "oracle (not vision)" if risk == "oracle" else risk
        section = f"{env.capitalize()} — risk: {risk_label}, latency: {latency}"
        got = table[(section, report.scenario_label(sc), report.method_label(method))]
        goal = [r for r in rs if r["outcome"] == "goal"]
        safe = [r for r in rs if r["outcome"] != "collision"]
        want = [f"{len(goal)}/{len(rs)}",
                str(sum(r["outcome"] == "collision" for r in rs)),
                str(sum(r["outcome"] == "timeout" for r in rs)),
                _stat_text([float(r["time_to_goal_s"]) for r in goal], len(rs)),
                _stat_text([float(r["min_margin_m"]) for r in safe if r["min_margin_m"]],
                           len(rs)),
                _stat_text([float(r["path_length_m"]) for r in safe], len(rs))]
        assert got == want, (env, sc, method)
    return len(groups)


def _synthetic_rows(rng: np.random.Generator) -> list[dict]:
    rows = []
    for env in ("toy", "warehouse"):
        for sc in ("frontal", "cluttered"):
            for m in report.MAIN_METHODS:
                for seed in range(5):
                    outcome = rng.choice(["goal", "goal", "collision", "timeout"])
                    row = dict.fromkeys(runner.COLUMNS)
                    row.update(env=env, scenario=sc, method=m, risk="oracle",
                               latency="modeled", seed=seed, outcome=str(outcome),
                               success=bool(outcome == "goal"),
                               time_to_goal_s=float(rng.uniform(8, 14)) if outcome == "goal"
                               else None,
                               min_margin_m=float(rng.uniform(-0.05, 2.0)),
                               path_length_m=float(rng.uniform(9, 15)), params_sha="x")
                    rows.append(row)
    rows[0].update(error="RuntimeError: boom", outcome="error", success=False)
    return rows


def test_table_matches_recomputation_on_mixed_outcomes(tmp_path):
    rows = _synthetic_rows(np.random.default_rng(7))
    with runner.ResultsWriter(tmp_path / "results.csv") as w:
        for r in rows:
            w.append(r)
    back = runner.read_results(tmp_path / "results.csv")
    assert len(back) == len(rows)
    report.write_reports(tmp_path, back, settings={"runs": 5})
    assert _check_table_against_csv(tmp_path) == 2 * 2 * len(report.MAIN_METHODS)
    assert "1 rollouts raised an error" in (tmp_path / "report.md").read_text()


# ----------------------------------------------------------------- claims

def _cells_for(pattern: dict) -> dict:
    """pattern: method -> (outcome per setup, time, path) for one run in each of 8 setups."""
    rows = []
    setups = [(e, s) for e in ("toy", "warehouse") for s in report.SCENARIO_LABELS]
    for m, (outcomes, time_s, path) in pattern.items():
        for (env, sc), outcome in zip(setups, outcomes, strict=True):
            rows.append(dict(env=env, scenario=sc, method=m, risk="oracle", latency="modeled",
                             seed=0, outcome=outcome, success=outcome == "goal",
                             time_to_goal_s=time_s if outcome == "goal" else None,
                             min_margin_m=0.3, path_length_m=path, error=None))
    return report.summarize(rows)


PAPERLIKE = {
    "alphaadj": (["goal"] * 8, 10.0, 12.0),
    "no_cap": (["goal"] * 6 + ["collision"] * 2, 10.5, 12.2),
    "fixed_min": (["goal"] * 7 + ["timeout"], 11.5, 14.0),
    "fixed_max": (["goal"] * 2 + ["collision"] * 6, 9.5, 11.0),
}


def test_claims_pass_on_the_papers_pattern_and_differ_when_broken():
    verdicts = {c.text: c.verdict for c in
                report.check_claims(_cells_for(PAPERLIKE), ("oracle", "modeled"))}
    assert set(verdicts.values()) == {"PASS"} and len(verdicts) == 6
    broken = dict(PAPERLIKE, fixed_max=(["goal"] * 8, 9.5, 11.0),
                  alphaadj=(["goal"] * 7 + ["collision"], 10.0, 12.0))
    claims = report.check_claims(_cells_for(broken), ("oracle", "modeled"))
    differ = [c.text for c in claims if c.verdict == "DIFFERS"]
    assert any("AlphaAdj" in t for t in differ) and any("α_max" in t for t in differ)
    # No cap still collides in warehouse dynamic, where AlphaAdj does not.
    assert any(c.verdict == "PASS" and "no cap" in c.text for c in claims)


def test_min_extra_path_and_time_count_only_setups_where_both_reached_the_goal():
    pattern = dict(PAPERLIKE, fixed_min=(["goal"] * 7 + ["timeout"], 11.5, 14.0))
    cells = _cells_for(pattern)
    d = report.mean_delta(cells, ("oracle", "modeled"), "fixed_min", "alphaadj", "path")
    assert d.setups == 7
    assert math.isclose(d.absolute, 2.0) and math.isclose(d.percent, 100 * 2.0 / 12.0)
    t = report.mean_delta(cells, ("oracle", "modeled"), "fixed_min", "alphaadj", "time")
    assert t.setups == 7 and math.isclose(t.absolute, 1.5)


# ------------------------------------------------------------- runner units

def test_failed_rollout_becomes_an_error_row_and_is_retried_on_resume(tmp_path):
    bad = runner.Job("toy", str(tmp_path / "missing.yaml"), "alphaadj", "oracle", "modeled", 0)
    row = runner.run_task(runner.Task(bad), runner.AlphaAdjParams(), None)
    assert row["error"] and "missing.yaml" in row["error"] and row["outcome"] == "error"
    s = runner.run_batch([runner.Task(bad)], tmp_path, jobs=1, progress=False)
    assert s.errors == 1
    assert runner.pending_tasks([runner.Task(bad)], tmp_path,
                                runner.params_sha(runner.AlphaAdjParams()))


def test_results_writer_refuses_a_file_with_other_columns(tmp_path):
    (tmp_path / "results.csv").write_text("env,scenario,method,risk,latency,seed,foo\n")
    with pytest.raises(ValueError, match="fresh --out"):
        runner.ResultsWriter(tmp_path / "results.csv")


def test_results_writer_names_the_columns_an_older_file_lacks(tmp_path):
    older = [c for c in runner.COLUMNS if c != "wall_lag_p99_ms"]
    (tmp_path / "results.csv").write_text(",".join(older) + "\n")
    with pytest.raises(ValueError, match=r"lacks \['wall_lag_p99_ms'\];"):
        runner.ResultsWriter(tmp_path / "results.csv")


def test_a_second_batch_on_the_same_folder_is_refused(tmp_path):
    job = runner.Job("toy", "frontal", "alphaadj", "oracle", "modeled", 0)
    with runner._exclusive(tmp_path), pytest.raises(ValueError, match="another batch"):
        runner.run_batch([runner.Task(job)], tmp_path, jobs=1, progress=False)
    assert not (tmp_path / "results.csv").exists()


def test_job_slugs_are_unique_and_file_safe():
    jobs = runner.make_jobs(["toy"], ["frontal", "a/b c.yaml"], ["fixed:0.3", "alphaadj"],
                            ["llava:/x/y", "http://h:1/v1"], ["modeled"], [0, 1])
    slugs = [j.slug() for j in jobs]
    assert len(set(slugs)) == len(jobs)
    assert all(set(s) <= set("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789._-")
               for s in slugs)


def test_risk_example_picks_low_medium_high():
    frames = [(0.1 * i, np.zeros((2, 2, 3), np.uint8), r)
              for i, r in enumerate([0.4, None, 0.05, 0.9, 0.5, 0.3])]
    picks = figures.pick_risk_examples(frames)
    assert [p[1][2] for p in picks] == [0.05, 0.5, 0.9]
    assert figures.pick_risk_examples([(0.0, None, None)]) == []


@pytest.mark.parametrize("argv, field", [
    (["--runs", "0"], "--runs"), (["--envs", "mars"], "--envs"),
    (["--methods", "fastest"], "--methods"), (["--risk", "bogus"], "--risk"),
    (["--scenarios", "nowhere"], "--scenarios"), (["--latency", "soon"], "--latency"),
    (["--sweep-alphas", "0.1,x"], "--sweep-alphas"), (["--jobs", "0"], "--jobs")])
def test_bad_options_fail_with_a_message_naming_the_option(argv, field, tmp_path, capsys):
    rc = reproduce_cli.main([*argv, "--out", str(tmp_path / "o")])
    assert rc == 2
    assert field in capsys.readouterr().err
    assert not (tmp_path / "o" / "results.csv").exists()


def test_fixed_alphas_and_cap_only_run_once_and_share_their_row_across_risks(tmp_path):
    """A fixed alpha never reads the risk, and cap only reads only when answers arrive (the
    same for two oracles under modeled latency): reproduce runs each once, and the report rows
    of the other risk are that run's, which equal runs of their own."""
    argv = ["--risk", "oracle,oracle_geometric", "--envs", "toy", "--scenarios", "frontal",
            "--methods", "alphaadj", "fixed_min", "cap_only", "--runs", "1",
            "--sweep-alphas", "none", "--jobs", "1", "--no-progress", "--out", str(tmp_path)]
    assert reproduce_cli.main(argv) == 0
    plan = reproduce_cli.build_plan(_parse(argv))
    ran = {runner.row_key(r) for r in runner.read_results(tmp_path / "results.csv")}
    assert ran == {t.job.key() for t in reproduce_cli.plan_tasks(plan)}
    assert sorted(k[3] for k in ran if k[2] == "fixed_min") == ["oracle"]
    assert sorted(k[3] for k in ran if k[2] == "cap_only") == ["oracle"]
    assert sorted(k[3] for k in ran if k[2] == "alphaadj") == ["oracle", "oracle_geometric"]
    rows, _, shared_jobs = reproduce_cli.plan_rows(plan)
    assert sorted(j.method for j in shared_jobs) == ["cap_only", "fixed_min"]
    skip = {"risk", "risk_backend", "params_sha", "error"}
    for method in ("fixed_min", "cap_only"):
        shared = {r["risk"]: r for r in rows if r["method"] == method}
        assert sorted(shared) == ["oracle", "oracle_geometric"]
        assert shared["oracle_geometric"]["risk_backend"] == "oracle_geometric"
        own = runner.run_task(runner.Task(runner.Job(
            "toy", "frontal", method, "oracle_geometric", "modeled", 0)), plan.params, None)
        for c in runner.DETERMINISTIC_COLUMNS:
            if c not in skip:
                assert runner._parse(c, runner._format(own[c])) == shared["oracle_geometric"][c], \
                    (method, c)
    report_md = (tmp_path / "report.md").read_text()
    assert "1 of the fixed alphas" in report_md
    assert "1 of cap only under modeled latency" in report_md
    # Had the stand-in missed an answer, it would no longer stand for the other oracle's run.
    path = tmp_path / "results.csv"
    with path.open(newline="") as f:
        raw = list(csv.DictReader(f))
    for r in raw:
        if r["method"] == "cap_only":
            r["vlm_invalid"], r["vlm_valid"] = "1", str(int(r["vlm_valid"]) - 1)
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(raw[0]))
        writer.writeheader()
        writer.writerows(raw)
    assert [t.job.key() for t in reproduce_cli.unshared_tasks(plan)] == [
        ("toy", "frontal", "cap_only", "oracle_geometric", "modeled", 0)]
    rows, _, _ = reproduce_cli.plan_rows(plan)
    assert [r["risk"] for r in rows if r["method"] == "cap_only"] == ["oracle"]
    # Rerun, the command runs that job itself (its second batch) and reports it as its own.
    assert reproduce_cli.main(argv) == 0
    rows, _, shared_jobs = reproduce_cli.plan_rows(plan)
    assert sorted(r["risk"] for r in rows if r["method"] == "cap_only") == [
        "oracle", "oracle_geometric"]
    assert [j.method for j in shared_jobs] == ["fixed_min"]
    assert "1 of the fixed alphas" in (tmp_path / "report.md").read_text()
    assert "cap only under" not in (tmp_path / "report.md").read_text()


def test_cap_only_under_the_embedded_model_equals_cap_only_under_the_oracle():
    """What the sharing relies on: cap only reads no risk value, so with modeled latency its
    run under the embedded model (which answered every query) is the oracle's, row for row."""
    params = runner.AlphaAdjParams()
    own = {risk: runner.run_task(runner.Task(runner.Job("toy", "person_steps_out", "cap_only",
                                                        risk, "modeled", 3)), params, None)
           for risk in ("embedded", "oracle")}
    assert own["embedded"]["vlm_invalid"] == 0 and own["embedded"]["vlm_valid"] > 10
    skip = {"risk", "risk_backend", "params_sha", "error"}
    for c in runner.DETERMINISTIC_COLUMNS:
        if c not in skip:
            assert own["embedded"][c] == own["oracle"][c], c


def test_cap_only_is_shared_only_with_backends_that_answer_every_query(tmp_path):
    """An image backend (its answers may fail) or wall-clock latency runs cap only itself; a
    stand-in run that missed an answer does not stand for an oracle's, which then runs."""
    plan = reproduce_cli.build_plan(_parse(
        ["--risk", "oracle,embedded,http://127.0.0.1:9/v1", "--latency", "modeled,wall",
         "--envs", "toy", "--scenarios", "frontal", "--methods", "cap_only", "--runs", "1",
         "--sweep-alphas", "none", "--out", str(tmp_path)]))
    assert reproduce_cli.figure_plan(plan).risk == "embedded"
    shared = {(j.risk, j.latency) for j in reproduce_cli.planned_jobs(plan)
              if reproduce_cli.shared_job(plan, j) is not None}
    assert shared == {("oracle", "modeled")}
    job = runner.Job("toy", "frontal", "cap_only", "oracle", "modeled", 0)
    answered = {"vlm_requests": 41, "vlm_valid": 40, "vlm_invalid": 0, "error": None}
    assert reproduce_cli.shared_row_stands(job, answered)
    assert not reproduce_cli.shared_row_stands(job, {**answered, "vlm_valid": 39,
                                                     "vlm_invalid": 1})
    assert not reproduce_cli.shared_row_stands(job, {**answered, "error": "boom"})
    fixed = dc.replace(job, method="fixed_min")
    assert reproduce_cli.shared_row_stands(fixed, {**answered, "vlm_invalid": 3})


def test_batch_summaries_add_up():
    a = runner.BatchSummary(total=3, skipped=1, ran=2, errors=0, wall_s=1.5, error_messages=[])
    b = runner.BatchSummary(total=2, skipped=0, ran=2, errors=1, wall_s=0.5,
                            error_messages=["boom"])
    assert a.merged(b) == runner.BatchSummary(total=5, skipped=1, ran=4, errors=1, wall_s=2.0,
                                              error_messages=["boom"])
