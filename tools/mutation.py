"""Mutation testing of the core with mutmut, one module at a time against its fast tests.

    nice -n 10 python3 tools/mutation.py                      # every covered module
    nice -n 10 python3 tools/mutation.py alpha_cap parse      # some of them
    python3 tools/mutation.py --list                          # the module -> tests map
    python3 tools/mutation.py --no-run alpha_cap              # the last run's results again

Each module runs in its own copy of the tree under build/mutation/ (the working tree is
never mutated), with mutmut's [tool.mutmut] settings from pyproject.toml plus that module's
``only_mutate`` and test selection. mutmut runs, per mutant, only the selected tests that
reach the mutated function. Prints module, mutants, killed, survived, kill rate; then every
survivor that docs/MUTATION_SURVIVORS.md does not explain (``--write-record`` adds them
there with a TODO reason and drops the ones now killed). Exit 1 when a module is below
``--fail-under`` or a survivor is unexplained.
"""

from __future__ import annotations

import argparse
import fnmatch
import json
import re
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

ROOT = Path(__file__).resolve().parents[1]
PKG = "alphaadj_drake"
RECORD = ROOT / "docs" / "MUTATION_SURVIVORS.md"

# Tests every module also runs: the paper's constants and the mutation-driven tests.
COMMON_TESTS = ("tests/test_paper_constants.py", "tests/test_mut_*.py")
NOT_TESTS_OF_THE_CODE = ("tests/test_mut_tool.py",)  # this tool's own tests
_MATH = ("tests/test_math.py", "tests/test_systems.py")
# module (under alphaadj_drake/) -> its fast tests. The first group is the stable core.
MODULES: dict[str, tuple[str, ...]] = {
    "systems/alpha_cap.py": _MATH,
    "systems/risk_to_alpha.py": _MATH,
    "systems/alpha_fusion.py": _MATH,
    "systems/safety_geometry.py": _MATH,
    "systems/nominal_controller.py": _MATH,
    "systems/differential_drive_robot.py": _MATH,
    "models/prompt.py": ("tests/test_parse.py",),
    "models/parse.py": ("tests/test_parse.py",),
    "systems/obstacle_source.py": _MATH + ("tests/test_scenario_files.py",
                                           "tests/test_semantic*.py"),
    # Changing fast: run them, but expect their survivors to move.
    "systems/unicycle_command.py": _MATH,
    "systems/cbf_qp_controller.py": _MATH + (
        "tests/test_cbf_qp.py", "tests/test_qp_edge_cases.py", "tests/test_escape_weights.py",
        "tests/test_heading_safe.py", "tests/test_yield_straight.py", "tests/test_brake_bound.py",
        "--deselect=tests/test_cbf_qp.py::test_qp_matches_exact_solver_on_1000_random_states",
        "--deselect=tests/test_brake_bound.py::"   # a whole Monte-Carlo rollout per mutant
        "test_monte_carlo_layout_2_the_escape_no_longer_drives_into_the_static_obstacle"),
    "systems/async_risk_estimator.py": ("tests/test_async_estimator.py",) + tuple(
        f"--deselect=tests/test_async_estimator.py::{t}" for t in (  # they wait on the clock
            "test_loop_runs_all_1800_steps_whatever_the_backend_does[HangingRisk]",
            "test_wall_mode_survives_the_http_server_dying_mid_run",
            "test_inline_backends_run_at_capture_only_with_modeled_latency[wall]",
            "test_wall_lag_monitor_measures_lateness_against_real_time")),
    "systems/navigation_monitor.py": ("tests/test_systems.py",),
    "systems/risk_memory.py": ("tests/test_risk_memory.py",),
    "systems/planning_shield.py": (
        "tests/test_planning_shield.py", "tests/test_escape_search.py") + tuple(
        f"--deselect=tests/test_escape_search.py::test_the_benchmark_{t}" for t in (
            # they import benchmarks/, which is not copied
            "searches_the_collisions_of_the_main_method", "counts_witnesses_per_group",
            "refuses_bad_leads", "reads_the_runs_params_and_defaults_a_missing_section",
            "marks_each_lead_and_flags_a_rerun_that_differs")),
    "systems/scene_pose_source.py": ("tests/test_scene.py",),
    "systems/egocentric_camera.py": ("tests/test_camera.py",),
    "models/server.py": tuple(f"tests/test_server.py::{t}" for t in (  # the validation ones
        "test_bad_requests_get_status_and_json_error", "test_multipart_without_image_or_context",
        "test_oversized_body_and_image_are_rejected", "test_make_app_checks_its_arguments",
        "test_decompression_bomb_is_refused_at_the_default_limit",
        "test_with_a_key_every_route_but_health_needs_the_bearer_header",
        "test_401_says_how_to_authenticate", "test_make_app_refuses_an_unusable_key",
        "test_h_min_and_speed_reach_the_model_sent_or_read_from_the_context")),
    "experiments/report.py": (
        "tests/test_experiments.py::test_table_matches_recomputation_on_mixed_outcomes",
        "tests/test_experiments.py::test_claims_pass_on_the_papers_pattern_and_differ_when_broken",
        "tests/test_experiments.py::"
        "test_min_extra_path_and_time_count_only_setups_where_both_reached_the_goal"),
}
# Only these functions of a module are mutated (fnmatch on ``f`` or ``Class.method``): the
# server's request validation and the report's claim logic, not its serving or its writers.
FUNCTIONS: dict[str, tuple[str, ...]] = {
    "models/server.py": ("content_coding", "decode_content", "decode_png", "_check_context",
                         "_query_numbers", "_check_length", "_read_body", "_read_form",
                         "_form_text", "_read_risk_request", "_chat_inputs", "require_api_key",
                         "json_errors"),
    "experiments/report.py": ("Stat.of", "Cell.*", "cell_of", "summarize", "mean_delta",
                              "headlines", "Claim.*", "check_claims"),
}
STATUS_KILLED = {"killed", "timeout", "caught by type check", "segfault"}
STATUS_SURVIVED = {"survived", "no tests"}


@dataclass
class Result:
    module: str
    statuses: dict[str, str] = field(default_factory=dict)  # mutant name -> status
    diffs: dict[str, str] = field(default_factory=dict)  # survivor name -> diff
    seconds: float = 0.0
    error: str = ""

    def count(self, kinds) -> int:
        return sum(s in kinds for s in self.statuses.values())

    @property
    def rate(self) -> float:
        k, s = self.count(STATUS_KILLED), self.count(STATUS_SURVIVED)
        return 100.0 * k / (k + s) if k + s else float("nan")


def _short(module: str) -> str:
    return Path(module).stem


def resolve_modules(names) -> list[str]:
    if not names:
        return list(MODULES)
    out = []
    for name in names:
        hits = [m for m in MODULES if name in (m, _short(m), f"{PKG}/{m}")]
        if not hits:
            raise SystemExit(f"unknown module {name!r}: pick from {[_short(m) for m in MODULES]}")
        out += hits
    return out


def tests_for(module: str, root: Path = ROOT, common: bool = True) -> list[str]:
    files = []
    for pattern in MODULES[module] + (COMMON_TESTS if common else ()):
        if pattern.startswith("-"):  # a pytest option, e.g. --deselect=NODE
            files.append(pattern)
        elif "::" in pattern:  # one test by its node id
            files += [pattern] if (root / pattern.split("::")[0]).exists() else []
        else:
            files += sorted(str(p.relative_to(root)) for p in root.glob(pattern))
    return [f for f in dict.fromkeys(files) if f not in NOT_TESTS_OF_THE_CODE]


def _toml_list(values) -> str:
    return json.dumps(list(values))  # a JSON list of strings is a TOML array


def workspace_pyproject(module: str, tests: list[str]) -> str:
    """The repository's pyproject.toml with [tool.mutmut] narrowed to one module."""
    text = (ROOT / "pyproject.toml").read_text()
    base = tomllib.loads(text).get("tool", {}).get("mutmut", {})
    text = re.sub(r"(?ms)^\[tool\.mutmut\]\n.*?(?=^\[|\Z)", "", text)
    conf = dict(base)
    conf["source_paths"] = [PKG]
    conf["only_mutate"] = [f"{PKG}/{module}"]
    conf["pytest_add_cli_args_test_selection"] = tests
    conf["use_git_change_detection"] = False
    lines = ["", "[tool.mutmut]"]
    for key, value in conf.items():
        if isinstance(value, bool):
            lines.append(f"{key} = {'true' if value else 'false'}")
        elif isinstance(value, (int, float)):
            lines.append(f"{key} = {value}")
        elif isinstance(value, str):
            lines.append(f"{key} = {json.dumps(value)}")
        else:
            lines.append(f"{key} = {_toml_list(value)}")
    return text.rstrip() + "\n" + "\n".join(lines) + "\n"


def _copy_tree(work: Path) -> None:
    if work.exists():
        shutil.rmtree(work)
    work.mkdir(parents=True)
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", ".hypothesis")
    shutil.copytree(ROOT / PKG, work / PKG, ignore=ignore)
    shutil.copytree(ROOT / "tests", work / "tests", ignore=ignore)


_DIFFS = """
import json, sys
from mutmut.mutation.diff_apply import get_diff_for_mutant
out = {}
for name in sys.argv[1:]:
    try:
        out[name] = get_diff_for_mutant(name)
    except Exception as e:
        out[name] = f"(no diff: {e})"
print(json.dumps(out))
"""


def run_module(module: str, workdir: Path, max_children: int, log, common: bool = True,
               run: bool = True) -> Result:
    """Run mutmut on one module in a fresh copy (``run=False``: read the last run's results)."""
    from mutmut.stats import status_by_exit_code

    res = Result(module)
    work = workdir / _short(module)
    returncode = 0
    if run:
        _copy_tree(work)
        tests = tests_for(module, work, common)
        (work / "pyproject.toml").write_text(workspace_pyproject(module, tests))
        t0 = time.monotonic()
        with open(work / "mutmut.log", "w") as out:
            returncode = subprocess.run(
                [sys.executable, "-m", "mutmut", "run", "--max-children", str(max_children),
                 *mutant_globs(module)], cwd=work, stdout=out, stderr=subprocess.STDOUT).returncode
        res.seconds = time.monotonic() - t0
    elif not (work / "pyproject.toml").exists():
        res.error = f"no earlier run in {work}"
        return res
    mutants_dir = tomllib.loads((work / "pyproject.toml").read_text())["tool"]["mutmut"].get(
        "mutants_dir", "mutants")
    meta = work / mutants_dir / PKG / (module + ".meta")
    if not meta.exists():
        res.error = f"mutmut exited {returncode}, see {work / 'mutmut.log'}"
        return res
    codes = json.loads(meta.read_text())["exit_code_by_key"]
    keep = FUNCTIONS.get(module)
    for name, code in codes.items():
        if keep and not any(fnmatch.fnmatch(function_of(name), f) for f in keep):
            continue
        res.statuses[name] = status_by_exit_code[code]
    log_text = (work / "mutmut.log").read_text(errors="replace")
    if "could not find any test case for any mutant" in log_text:
        res.statuses = dict.fromkeys(res.statuses, "no tests")  # none of its tests reach it
        res.diffs = {n: "(no test reaches this module)" for n in res.statuses}
        return res
    if returncode != 0 or "not checked" in res.statuses.values():
        tail = log_text.strip().splitlines()[-3:]
        res.error = f"mutmut exited {returncode}: {' | '.join(tail)}"
        return res
    survivors = [n for n, s in res.statuses.items() if s in STATUS_SURVIVED]
    if survivors:
        got = subprocess.run([sys.executable, "-c", _DIFFS, *survivors], cwd=work,
                             capture_output=True, text=True)
        try:
            res.diffs = json.loads(got.stdout.strip().splitlines()[-1])
        except (IndexError, json.JSONDecodeError):
            res.diffs = {n: "(no diff)" for n in survivors}
    log(f"{module}: {len(res.statuses)} mutants in {res.seconds:.0f} s")
    return res


def mutant_globs(module: str) -> list[str]:
    """mutmut's mutant-name patterns for FUNCTIONS[module] (none: the whole module)."""
    dotted = f"{PKG}.{module[:-3].replace('/', '.')}"
    out = []
    for f in FUNCTIONS.get(module, ()):
        cls, _, meth = f.rpartition(".")
        out.append(f"{dotted}.xǁ{cls}ǁ{meth}__mutmut_*" if cls else f"{dotted}.x_{f}__mutmut_*")
    return out


def function_of(mutant: str) -> str:
    """``pkg.mod.xǁClsǁmeth__mutmut_3`` -> ``Cls.meth``; ``pkg.mod.x_f__mutmut_1`` -> ``f``."""
    tail = mutant.rsplit(".", 1)[-1].rsplit("__mutmut_", 1)[0]
    if tail.startswith("xǁ"):
        cls, meth = tail[2:].split("ǁ", 1)
        return f"{cls}.{meth}"
    return tail[2:] if tail.startswith("x_") else tail


def changed_lines(diff: str) -> tuple[str, str]:
    """(removed, added) code of a mutant's diff, whitespace-normalised: the record's key."""
    minus = [ln[1:] for ln in diff.splitlines() if ln.startswith("-") and not ln.startswith("---")]
    plus = [ln[1:] for ln in diff.splitlines() if ln.startswith("+") and not ln.startswith("+++")]
    norm = lambda lines: " / ".join(" ".join(x.split()) for x in lines)  # noqa: E731
    return norm(minus), norm(plus)


# The record: one section per survivor.
#   ### systems/alpha_cap.py: AlphaCap.__init__
#   ```diff
#   -    old line
#   +    new line
#   ```
#   Why: the reason.
_ENTRY = re.compile(r"(?ms)^### (?P<module>\S+): (?P<func>\S+)\n```diff\n(?P<diff>.*?)^```\n"
                    r"(?P<why>.*?)(?=^### |^## |\Z)")


def read_record(path: Path = RECORD) -> tuple[str, list[dict]]:
    text = path.read_text() if path.exists() else ""
    head = text.split("\n### ", 1)[0] if "\n### " in text else text
    entries = [dict(module=m["module"], func=m["func"], diff=m["diff"],
                    why=m["why"].strip(), key=(m["module"], *changed_lines(m["diff"])))
               for m in _ENTRY.finditer(text)]
    return head, entries


def _entry_text(e: dict) -> str:
    diff = e["diff"] if e["diff"].endswith("\n") else e["diff"] + "\n"
    return f"### {e['module']}: {e['func']}\n```diff\n{diff}```\n{e['why']}\n"


def survivor_entries(res: Result) -> list[dict]:
    out = []
    for name, diff in res.diffs.items():
        body = "\n".join(ln for ln in diff.splitlines()
                         if ln[:1] in "-+" and not ln.startswith(("---", "+++")))
        out.append(dict(module=res.module, func=function_of(name), diff=body + "\n",
                        why="Why: TODO (unexplained)", key=(res.module, *changed_lines(diff))))
    return out


def write_record(results: list[Result], path: Path = RECORD) -> None:
    head, old = read_record(path)
    done = {r.module for r in results if not r.error}
    reasons = {e["key"]: e["why"] for e in old}
    kept = [e for e in old if e["module"] not in done]
    for r in results:
        for e in survivor_entries(r):
            e["why"] = reasons.get(e["key"], e["why"])
            kept.append(e)
    order = {m: i for i, m in enumerate(MODULES)}
    kept.sort(key=lambda e: (order.get(e["module"], 99), e["func"]))
    seen, body = set(), []
    for e in kept:
        if (e["module"], e["func"], e["key"]) not in seen:
            seen.add((e["module"], e["func"], e["key"]))
            body.append(_entry_text(e))
    path.write_text(head.rstrip() + "\n\n" + "\n".join(body))


def print_table(results: list[Result]) -> None:
    rows = [("module", "mutants", "killed", "survived", "other", "kill rate", "time")]
    for r in results:
        n = len(r.statuses)
        k, s = r.count(STATUS_KILLED), r.count(STATUS_SURVIVED)
        rate = "error" if r.error else f"{r.rate:.1f}%"
        rows.append((r.module, str(n), str(k), str(s), str(n - k - s), rate, f"{r.seconds:.0f}s"))
    widths = [max(len(row[i]) for row in rows) for i in range(len(rows[0]))]
    for row in rows:
        print("  ".join(c.ljust(w) if i == 0 else c.rjust(w)
                        for i, (c, w) in enumerate(zip(row, widths, strict=True))))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("modules", nargs="*", help="short names (alpha_cap) or paths; default all")
    ap.add_argument("--list", action="store_true", help="print the module -> tests map")
    ap.add_argument("--workdir", type=Path, default=ROOT / "build" / "mutation")
    ap.add_argument("--max-children", type=int, default=2, help="parallel mutant runs")
    ap.add_argument("--fail-under", type=float, default=90.0, help="kill rate, percent")
    ap.add_argument("--write-record", action="store_true",
                    help=f"update {RECORD.relative_to(ROOT)} with this run's survivors")
    ap.add_argument("--show", action="store_true", help="print every survivor's diff")
    ap.add_argument("--no-run", action="store_true",
                    help="report the last run's results in --workdir again (after editing the record)")
    ap.add_argument("--baseline", action="store_true",
                    help="leave out the tests written against mutants (the 'before' numbers)")
    args = ap.parse_args(argv)
    modules = resolve_modules(args.modules)
    if args.list:
        for m in modules:
            print(f"{m}: {' '.join(tests_for(m, common=not args.baseline))}")
        return 0
    log = lambda msg: print(msg, file=sys.stderr, flush=True)  # noqa: E731
    results = [run_module(m, args.workdir, args.max_children, log, not args.baseline,
                          run=not args.no_run) for m in modules]
    print_table(results)
    _, record = read_record()
    explained = {e["key"] for e in record if "TODO" not in e["why"]}
    unexplained = []
    for r in results:
        if r.error:
            print(f"{r.module}: {r.error}")
        for e in survivor_entries(r):
            if args.show or e["key"] not in explained:
                unexplained += [e] if e["key"] not in explained else []
                print(f"\n{'unexplained' if e['key'] not in explained else 'explained'} "
                      f"survivor {e['module']}: {e['func']}\n{e['diff']}", end="")
    if args.write_record:
        write_record(results)
    low = [r.module for r in results if r.error or not r.rate >= args.fail_under]
    if low:
        print(f"\nbelow {args.fail_under:.0f}%: {', '.join(low)}")
    if unexplained:
        print(f"\n{len(unexplained)} survivors not explained in {RECORD.relative_to(ROOT)}")
    return 1 if low or unexplained else 0


if __name__ == "__main__":
    sys.exit(main())
