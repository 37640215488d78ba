"""The ``alphaadj`` command line as a new user meets it: preflight, warnings, summary, env
precedence, output folders, example scenes, --help defaults, --params errors, Meshcat, and
what ``reproduce --quick`` leaves out. Every command runs in-process through ``main(argv)``."""

from __future__ import annotations

import argparse
import asyncio
import io
import json
import socket
import sys
from pathlib import Path

import pytest
from aiohttp import web

sys.path.insert(0, str(Path(__file__).parent))
from fixtures_vlm import EchoModel, serve, serve_app  # noqa: E402

from alphaadj_drake import cli  # noqa: E402
from alphaadj_drake.cli import common  # noqa: E402
from alphaadj_drake.cli import reproduce as reproduce_cli  # noqa: E402
from alphaadj_drake.cli import run as run_command  # noqa: E402
from alphaadj_drake.models import preflight  # noqa: E402
from alphaadj_drake.models.preflight import PreflightError, check_endpoint, probe_url  # noqa: E402

SHORT = 90   # control steps (1.5 s) for the scenes the run tests write


def dead_url() -> str:
    """A loopback URL on a port that nothing listens on (bound, then closed)."""
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return f"http://127.0.0.1:{port}"


def short_scene(tmp_path: Path, *, env=None, name="short", obstacle=True) -> Path:
    lines = [f"name: {name}", "start: [0.0, 0.0, 0.0]", "goal: [9.0, 0.0]",
             f"max_steps: {SHORT}"]
    if env is not None:
        lines.append(f"env: {env}")
    if obstacle:
        lines += ["obstacles:", "  - {name: c, center: [2.0, 0.05], radius: 0.3}"]
    path = tmp_path / f"{name}.yaml"
    path.write_text("\n".join(lines) + "\n")
    return path


def run_cli(argv, capsys):
    rc = cli.main(argv)
    out, err = capsys.readouterr()
    return rc, out, err


@pytest.fixture(autouse=True)
def _no_key(monkeypatch):
    monkeypatch.delenv(preflight.API_KEY_ENV, raising=False)


# ------------------------------------------------------------------ preflight

def _recording_app(routes: dict, seen: list):
    """An aiohttp app answering GET ``path`` with ``handler``; ``seen`` gets (path, auth)."""
    app = web.Application()
    for path, handler in routes.items():
        async def wrapped(request, handler=handler):
            seen.append((request.path, request.headers.get("Authorization")))
            return await handler(request)
        app.router.add_get(path, wrapped)
    return app


def test_preflight_asks_health_or_v1_models():
    assert probe_url("http://127.0.0.1:8000") == "http://127.0.0.1:8000/health"
    assert probe_url("http://127.0.0.1:8000/") == "http://127.0.0.1:8000/health"
    assert probe_url("http://h:9/v1") == "http://h:9/v1/models"
    assert probe_url("http://h:9/v1/") == "http://h:9/v1/models"
    with pytest.raises(ValueError):
        probe_url("ftp://h:9")


def test_preflight_passes_a_live_server_and_sends_the_key(monkeypatch):
    seen = []

    async def ok(request):
        return web.json_response({"status": "ok", "auth": "none"})

    async def models(request):
        return web.json_response({"object": "list", "data": [{"id": "m"}]})

    with serve_app(_recording_app({"/health": ok, "/v1/models": models}, seen)) as url:
        assert check_endpoint(url)["status"] == "ok"
        assert seen[-1] == ("/health", None)
        monkeypatch.setenv(preflight.API_KEY_ENV, "sekrit")
        assert check_endpoint(url + "/v1")["data"][0]["id"] == "m"
        assert seen[-1] == ("/v1/models", "Bearer sekrit")


def test_preflight_dead_port_names_the_url_and_the_reason():
    url = dead_url()
    with pytest.raises(PreflightError) as e:
        check_endpoint(url, timeout_s=2.0)
    assert e.value.url == url + "/health"
    assert url + "/health" in str(e.value) and "refused" in str(e.value).lower()
    assert "--no-preflight" in str(e.value)


@pytest.mark.parametrize("status, body, reason", [
    (500, "boom", "HTTP 500"),
    (404, "", "HTTP 404 Not Found; for an OpenAI-compatible server end the URL in /v1"),
    (200, "<html>hi</html>", "not JSON"),
    (200, "[1, 2]", "not a JSON object"),
])
def test_preflight_rejects_bad_answers(status, body, reason):
    async def handler(request):
        return web.Response(status=status, text=body)

    with serve_app(_recording_app({"/health": handler}, [])) as url:
        with pytest.raises(PreflightError, match=reason):
            check_endpoint(url)


def test_preflight_times_out_on_a_silent_server():
    async def slow(request):
        await asyncio.sleep(1.0)
        return web.json_response({})

    with serve_app(_recording_app({"/health": slow}, [])) as url:
        with pytest.raises(PreflightError, match="no answer within 0.2 s"):
            check_endpoint(url, timeout_s=0.2)


def test_preflight_checks_the_key_of_a_keyed_server(monkeypatch):
    with serve(EchoModel(), api_key="right") as url:
        with pytest.raises(PreflightError, match="requires an API key"):
            check_endpoint(url)
        monkeypatch.setenv(preflight.API_KEY_ENV, "wrong")
        with pytest.raises(PreflightError, match="401"):
            check_endpoint(url)
        monkeypatch.setenv(preflight.API_KEY_ENV, "right")
        assert check_endpoint(url)["auth"] == "bearer"


def test_run_with_a_dead_risk_url_exits_2_before_simulating(tmp_path, capsys):
    url = dead_url()
    out = tmp_path / "o"
    rc, _, err = run_cli(["run", "--risk", url, "--latency", "wall", "--out", str(out)], capsys)
    assert rc == 2
    assert f"{url}/health" in err and "refused" in err.lower()
    assert not out.exists()


def test_no_preflight_runs_and_warns_with_the_error_counts(tmp_path, capsys):
    scene = short_scene(tmp_path)
    rc, out, err = run_cli(["run", "--scenario", str(scene), "--risk", dead_url(),
                            "--no-preflight", "--no-randomize", "--out", str(tmp_path / "o")],
                           capsys)
    assert rc == 0
    m = json.loads((tmp_path / "o" / "metrics.json").read_text())
    assert m["vlm_valid"] == 0 and m["vlm_errors"].get("connection", 0) > 0
    warning = [ln for ln in err.splitlines() if ln.startswith("WARNING")]
    assert len(warning) == 1 and "no valid risk estimate" in warning[0]
    assert f"connection: {m['vlm_errors']['connection']}" in warning[0]
    assert "risk(http)=0/" in out


def test_fixed_methods_skip_the_preflight_and_the_risk_counts(tmp_path, capsys):
    scene = short_scene(tmp_path)
    rc, out, err = run_cli(["run", "--scenario", str(scene), "--method", "fixed_max",
                            "--risk", dead_url(), "--out", str(tmp_path / "o")], capsys)
    assert rc == 0 and "WARNING" not in err
    assert "stale=" not in out and "risk(" not in out and "qp_fallbacks=" in out


def test_a_live_server_passes_preflight_and_gives_estimates(tmp_path, capsys):
    scene = short_scene(tmp_path)
    with serve(EchoModel()) as url:
        rc, out, err = run_cli(["run", "--scenario", str(scene), "--risk", url,
                                "--no-randomize", "--out", str(tmp_path / "o")], capsys)
    assert rc == 0, err
    m = json.loads((tmp_path / "o" / "metrics.json").read_text())
    assert m["vlm_valid"] > 0
    assert "WARNING" not in err and f"risk(http)={m['vlm_valid']}/" in out


# ------------------------------------------------------------------ summary and warnings

def _metrics(**kw):
    m = {"scenario": "s", "env": "toy", "method": "alphaadj", "seed": 0, "outcome": "goal",
         "time_to_goal_s": 10.0, "path_length_m": 9.0, "min_margin_m": 0.3,
         "stale_fraction": 0.05, "qp_fallback_steps": 7, "vlm_valid": 20, "vlm_requests": 21,
         "risk_backend": "embedded", "vlm_errors": {}, "vlm_timeouts": 0, "vlm_skipped_busy": 0}
    m.update(kw)
    return m


@pytest.mark.parametrize("backend, kind", [
    ("embedded", "embedded"), ("embedded:/w.safetensors", "embedded"), ("oracle", "oracle"),
    ("tiny", "tiny"), ("llava:/models/x", "llava"), ("http://h:1", "http"),
    ("http:http://h:1/v1", "http"), ("https://h/v1", "http")])
def test_risk_kind(backend, kind):
    assert common.risk_kind(backend) == kind


@pytest.mark.parametrize("method, queries", [
    ("alphaadj", True), ("no_cap", True), ("cap_only", True), ("fixed_min", False),
    ("fixed_max", False), ("fixed:0.3", False)])
def test_which_methods_query_the_risk(method, queries):
    from alphaadj_drake.params import AlphaAdjParams
    assert common.method_queries_risk(method, AlphaAdjParams()) is queries


def test_summary_line_labels_the_backend_and_the_fallbacks():
    line = run_command.summary_line(_metrics(risk_backend="oracle"), Path("o"))
    assert "risk(oracle)=20/21 valid" in line and "qp_fallbacks=7" in line
    assert "stale=5.0%" in line and "vlm=" not in line and "qp_failures" not in line
    old = _metrics()
    del old["qp_fallback_steps"]
    old["qp_failures"] = 3
    assert "qp_fallbacks=3" in run_command.summary_line(old, Path("o"))
    fixed = run_command.summary_line(_metrics(method="fixed_max"), Path("o"), queries=False)
    assert "stale" not in fixed and "risk(" not in fixed


@pytest.mark.parametrize("kw, expect", [
    ({}, None),
    ({"vlm_valid": 0, "vlm_errors": {"timeout": 5, "connection": 9}}, "no valid risk estimate"),
    ({"stale_fraction": 0.51}, "stale 51.0% of the time"),
    ({"stale_fraction": 0.5}, None),
])
def test_run_warning(kw, expect):
    w = run_command.run_warning(_metrics(**kw), queries=True)
    if expect is None:
        assert w is None
    else:
        assert w.startswith("WARNING: ") and expect in w
    assert run_command.run_warning(_metrics(**kw), queries=False) is None


def test_warning_lists_errors_most_frequent_first():
    w = run_command.run_warning(_metrics(vlm_valid=0, vlm_errors={"timeout": 5, "connection": 9}),
                        queries=True)
    assert w.index("connection: 9") < w.index("timeout: 5")


# ------------------------------------------------------------------ env, out, scenarios

@pytest.mark.parametrize("file_env, flag, expect", [
    ("warehouse", None, "warehouse"), ("warehouse", "toy", "toy"), (None, None, "toy"),
    (None, "warehouse", "warehouse")])
def test_run_env_flag_beats_file_beats_default(tmp_path, capsys, file_env, flag, expect):
    scene = short_scene(tmp_path, env=file_env)
    argv = ["run", "--scenario", str(scene), "--method", "fixed_max", "--out", str(tmp_path / "o")]
    rc, out, _ = run_cli(argv + (["--env", flag] if flag else []), capsys)
    assert rc == 0
    assert json.loads((tmp_path / "o" / "metrics.json").read_text())["env"] == expect
    assert out.startswith(f"short/{expect} ")


def test_out_defaults_to_a_fresh_folder_per_run(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    scene = short_scene(tmp_path)
    for _ in range(2):
        assert run_cli(["run", "--scenario", str(scene), "--method", "fixed_max"], capsys)[0] == 0
    runs = sorted((tmp_path / "out").iterdir())
    assert len(runs) == 2 and all(r.name.startswith("run-") for r in runs)
    assert all((r / "metrics.json").is_file() for r in runs)


def test_out_refuses_a_folder_with_files_unless_forced(tmp_path, capsys):
    scene = short_scene(tmp_path)
    out = tmp_path / "o"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    argv = ["run", "--scenario", str(scene), "--method", "fixed_max", "--out", str(out)]
    rc, _, err = run_cli(argv, capsys)
    assert rc == 2 and "--force" in err and not (out / "metrics.json").exists()
    assert run_cli(argv + ["--force"], capsys)[0] == 0
    assert (out / "metrics.json").is_file() and (out / "keep.txt").read_text() == "mine"


def test_the_example_scene_ships_in_the_package():
    from alphaadj_drake.scenarios.schema import SCENARIO_DIR, load_scenario
    path = SCENARIO_DIR / "examples" / "my_scene.yaml"
    s = load_scenario(path)
    assert s.name == "my_scene" and s.env == "warehouse" and len(s.obstacles) == 3
    pyproject = (Path(__file__).parents[1] / "pyproject.toml").read_text()
    assert '"scenarios/examples/*.yaml"' in pyproject


def test_scenarios_lists_and_exports(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    rc, out, _ = run_cli(["scenarios"], capsys)
    assert rc == 0 and all(n in out for n in ("frontal", "dynamic_frontal", "my_scene"))
    rc, out, _ = run_cli(["scenarios", "--export", "my_scene"], capsys)
    assert rc == 0 and (tmp_path / "my_scene.yaml").is_file()
    rc, _, err = run_cli(["scenarios", "--export", "my_scene"], capsys)
    assert rc == 2 and "--force" in err
    rc, _, _ = run_cli(["scenarios", "--export", "dynamic", "--to", "sub/d.yaml"], capsys)
    assert rc == 0 and "SinusoidY" in (tmp_path / "sub" / "d.yaml").read_text()
    rc, _, err = run_cli(["scenarios", "--export", "nope"], capsys)
    assert rc == 2 and "my_scene" in err and "frontal" in err


def test_readme_usage_lines_run_verbatim(tmp_path, capsys, monkeypatch):
    """The README's `scenarios --export` then `run --scenario my_scene.yaml ...` lines."""
    monkeypatch.chdir(tmp_path)
    readme = (Path(__file__).parents[1] / "README.md").read_text()
    lines = [ln.split("#")[0].split() for ln in readme.splitlines()
             if ln.startswith("alphaadj ") and "my_scene" in ln]
    assert [ln[1] for ln in lines][:2] == ["scenarios", "run"], lines
    for argv in lines[:2]:
        rc, _, err = run_cli(argv[1:], capsys)
        assert rc == 0, err


# ------------------------------------------------------------------ help and params

@pytest.mark.parametrize("command, shown", [
    ("run", ["(default: alphaadj)", "(default: embedded)", "(default: 0)", "(default: frontal)"]),
    ("reproduce", ["(default: embedded)", "(default: modeled)", "(default: 0)"]),
    ("render", ["(default: 0.0)", "(default: 320)"]),
    ("serve", ["(default: 8000)", "(default: 127.0.0.1)"]),
])
def test_help_shows_defaults(capsys, command, shown):
    with pytest.raises(SystemExit) as e:
        cli.main([command, "--help"])
    assert e.value.code == 0
    text = " ".join(capsys.readouterr().out.split())  # unwrap
    for s in shown:
        assert s in text
    assert "(default: None)" not in text and "(default: False)" not in text


@pytest.mark.parametrize("yaml_text, needles", [
    ("fusion:\n  t_stal: 2.0\n", ["fusion.'t_stal'", "FusionParams", "'t_stale'",
                                  "'staleness_clock'"]),
    ("fusoin:\n  t_stale: 2.0\n", ["'fusoin'", "the sections are", "'fusion'", "'cap'"]),
    ("latency:\n  mode: 3\n", ["latency.mode", "str"]),
    ("fusion: 3\n", ["fusion must be a mapping of FusionParams"]),
    ("fusion:\n  t_stale: -1\n", ["fusion.t_stale"]),
    ("fusion: [\n", ["not valid YAML"]),
])
def test_params_errors_name_the_section_and_the_fields(tmp_path, capsys, yaml_text, needles):
    path = tmp_path / "p.yaml"
    path.write_text(yaml_text)
    with pytest.raises(ValueError) as e:
        common.load_params(path)
    for n in needles:
        assert n in str(e.value)
    assert str(path) in str(e.value)
    # run and reproduce report the same message, through the same loader
    rc, _, err = run_cli(["run", "--params", str(path), "--out", str(tmp_path / "o")], capsys)
    assert rc == 2 and str(e.value) in err
    rc = reproduce_cli.main(["--quick", "--params", str(path), "--out", str(tmp_path / "r")])
    assert rc == 2 and str(e.value) in capsys.readouterr().err


def test_params_loader_is_one_function(tmp_path):
    assert not hasattr(reproduce_cli, "_load_params")
    with pytest.raises(ValueError, match="--params: file .* does not exist"):
        common.load_params(tmp_path / "missing.yaml")


def test_empty_params_file_means_no_overrides(tmp_path):
    path = tmp_path / "p.yaml"
    path.write_text("# nothing\n")
    assert common.load_params(path) == common.load_params(None)
    path.write_text("fusion:\n  t_stale: 2.5\n")
    assert common.load_params(path).fusion.t_stale == 2.5


# ------------------------------------------------------------------ Meshcat

def test_meshcat_records_publishes_and_waits_for_enter(tmp_path, capsys, monkeypatch):
    import pydrake.geometry as geometry

    calls = []

    class SpyMeshcat(geometry.Meshcat):
        def StartRecording(self, *a, **kw):
            calls.append("start")
            return super().StartRecording(*a, **kw)

        def PublishRecording(self):
            calls.append("publish")
            self.html_before = len(self.StaticHtml())
            super().PublishRecording()
            self.html_after = len(self.StaticHtml())

    made = []
    monkeypatch.setattr(geometry, "StartMeshcat", lambda: made.append(SpyMeshcat()) or made[-1])

    class Terminal(io.StringIO):
        def isatty(self):
            return True

    stdin = Terminal("\n")
    monkeypatch.setattr(sys, "stdin", stdin)
    scene = short_scene(tmp_path)
    rc, out, _ = run_cli(["run", "--scenario", str(scene), "--method", "fixed_max", "--meshcat",
                          "--out", str(tmp_path / "o")], capsys)
    assert rc == 0 and calls == ["start", "publish"]
    # the animation went to the server (an empty recording adds ~300 bytes, this one ~12 kB)
    assert made[0].html_after - made[0].html_before > 4000
    assert stdin.tell() == 1                              # it waited for (and read) Enter
    assert "Press Enter" in out and made[0].web_url() in out


def test_meshcat_hold_does_not_block_without_a_terminal(capsys):
    class Pipe(io.StringIO):
        def readline(self, *a):
            raise AssertionError("must not read a non-terminal stdin")

    class FakeMeshcat:
        def web_url(self):
            return "http://localhost:7000"

    run_command.hold_meshcat(FakeMeshcat(), stdin=Pipe())
    assert "not waiting" in capsys.readouterr().err


# ------------------------------------------------------------------ reproduce

def _plan(argv):
    parser = argparse.ArgumentParser()
    reproduce_cli.configure_parser(parser)
    args = parser.parse_args(argv + ["--out", "unused"])
    return args, reproduce_cli.build_plan(args)


def test_reproduce_unicycle_overrides_the_params_file_mode(tmp_path):
    _, plan = _plan(["--quick", "--risk", "oracle"])
    assert plan.params.unicycle.mode == "executable"          # the default
    path = tmp_path / "p.yaml"
    path.write_text("unicycle:\n  mode: heading_safe\n  safe_margin: 0.05\n")
    _, plan = _plan(["--quick", "--risk", "oracle", "--params", str(path),
                     "--unicycle", "heading"])
    assert plan.params.unicycle.mode == "heading" and plan.params.unicycle.safe_margin == 0.05
    path.write_text("unicycle:\n  safe_margin: 0.5\n")          # > cbf.padding: heading_safe only
    _plan(["--quick", "--risk", "oracle", "--params", str(path), "--unicycle", "heading"])
    with pytest.raises(reproduce_cli.UsageError, match="--unicycle heading_safe: .*safe_margin"):
        _plan(["--quick", "--risk", "oracle", "--params", str(path), "--unicycle", "heading_safe"])


def test_quick_says_it_leaves_out_the_dynamic_scenes():
    args, plan = _plan(["--quick", "--risk", "oracle"])
    text = "; ".join(reproduce_cli.quick_left_out(args, plan))
    assert "dynamic, dynamic_frontal" in text and "moving-obstacle" in text
    assert "seeds 1..24" in text and "sweep points: 3 of 6" in text
    args, plan = _plan(["--quick", "--risk", "oracle", "--scenarios", "frontal", "dynamic",
                        "--runs", "3"])
    text = "; ".join(reproduce_cli.quick_left_out(args, plan))
    assert "dynamic" not in text and "seeds" not in text.split("sweep")[0]
    args, plan = _plan(["--risk", "oracle"])
    assert reproduce_cli.quick_left_out(args, plan) == []


def test_quick_note_reaches_stdout_and_report_md(tmp_path, capsys):
    rc = reproduce_cli.main(["--quick", "--report-only", "--risk", "oracle", "--no-progress",
                             "--out", str(tmp_path)])
    out = capsys.readouterr().out
    assert rc == 0
    assert "note: --quick left out scenarios dynamic, dynamic_frontal" in out
    report = (tmp_path / "report.md").read_text()
    assert "left out by --quick: scenarios dynamic, dynamic_frontal" in report


def test_reproduce_preflights_http_backends(tmp_path, capsys):
    url = dead_url()
    rc = reproduce_cli.main(["--quick", "--risk", url, "--no-progress", "--out", str(tmp_path)])
    err = capsys.readouterr().err
    assert rc == 2 and f"{url}/health" in err and "--no-preflight" in err
    assert not (tmp_path / "results.csv").exists()


def test_reproduce_warns_per_backend_without_valid_estimates():
    from alphaadj_drake.params import AlphaAdjParams
    rows = [
        {"method": "alphaadj", "risk": "http://h:1", "vlm_valid": 0, "stale_fraction": 1.0,
         "vlm_errors": json.dumps({"connection": 40}), "error": None},
        {"method": "no_cap", "risk": "http://h:1", "vlm_valid": 3, "stale_fraction": 0.9,
         "vlm_errors": json.dumps({"timeout": 2}), "error": None},
        {"method": "fixed_max", "risk": "http://h:1", "vlm_valid": 0, "stale_fraction": 1.0,
         "vlm_errors": None, "error": None},
        {"method": "alphaadj", "risk": "oracle", "vlm_valid": 30, "stale_fraction": 0.04,
         "vlm_errors": None, "error": None},
    ]
    lines = reproduce_cli.risk_warnings(rows, AlphaAdjParams())
    assert len(lines) == 1 and lines[0].startswith("WARNING: risk http://h:1: 1 of 2 rollouts")
    assert "1 more were stale" in lines[0] and "connection: 40" in lines[0]
