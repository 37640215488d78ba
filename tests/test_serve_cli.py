"""``alphaadj serve``: option errors, and a real server process that starts, answers, stops."""

import os

os.environ["HF_HUB_OFFLINE"] = "1"

import argparse  # noqa: E402
import gc  # noqa: E402
import json  # noqa: E402
import signal  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import threading  # noqa: E402
import urllib.request  # noqa: E402

import pytest  # noqa: E402
from fixtures_vlm import query, tiny_folder  # noqa: E402

from alphaadj_drake.models import server  # noqa: E402
from alphaadj_drake.models.http_client import HttpRiskModel  # noqa: E402


def parse(argv):
    return server.configure_parser(argparse.ArgumentParser()).parse_args(argv)


def test_defaults():
    args = parse([])
    assert (args.backend, args.mode, args.quant, args.host, args.port) == (
        "tiny", "generate", None, "127.0.0.1", 8000)


@pytest.mark.parametrize(("argv", "message"), [
    (["--backend", "llava"], "--model PATH is required"),
    (["--backend", "llava", "--model", "/no/such/llava"], "does not exist"),
    (["--backend", "tiny", "--device", "tpu"], "device"),
    (["--port", "70000"], "--port"),
    (["--max-body-mb", "0"], "--max-body-mb"),
])
def test_bad_options_exit_2_with_a_message(argv, message, capsys):
    assert server.run(parse(argv)) == 2
    assert message in capsys.readouterr().err


def test_serve_freezes_the_loaded_model_out_of_the_gc_while_serving(monkeypatch):
    seen = {}
    build = server.build_model

    def recording_build(args):
        model = build(args)
        seen["model"] = model
        seen["frozen_at_load"] = gc.get_freeze_count()
        return model

    def fake_serve(coroutine):
        coroutine.close()
        seen["frozen"] = gc.get_freeze_count()
        # gc.get_objects() lists the generations a collection scans, not the frozen heap.
        assert gc.is_tracked(seen["model"])
        seen["model_frozen"] = all(o is not seen["model"] for o in gc.get_objects())
    monkeypatch.setattr(server, "build_model", recording_build)
    monkeypatch.setattr(server.asyncio, "run", fake_serve)
    try:
        assert server.run(parse(["--backend", "embedded", "--port", "0"])) == 0
    finally:
        frozen_after = gc.get_freeze_count()
        gc.unfreeze()
    assert seen["frozen_at_load"] == 0 and seen["frozen"] > 0
    assert seen["model_frozen"], "the model loaded before the freeze is in the frozen heap"
    assert frozen_after == 0, "serving's end undoes the freeze"


@pytest.mark.parametrize("argv", [["--backend", "gpt"], ["--quant", "8bit"],
                                  ["--mode", "sample"]])
def test_choices_are_enforced_by_the_parser(argv):
    with pytest.raises(SystemExit):
        parse(argv)


def test_server_process_starts_answers_and_stops_on_sigterm():
    env = dict(os.environ, HF_HUB_OFFLINE="1", OMP_NUM_THREADS="1")
    cmd = [sys.executable, "-m", "alphaadj_drake.models.server", "--backend", "tiny",
           "--model", str(tiny_folder()), "--mode", "score", "--port", "0",
           "--torch-threads", "1"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, env=env,
                            text=True)
    banner = {}

    def read():
        for line in proc.stdout:
            if "risk service on " in line:
                banner["line"] = line
                return

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    reader.join(timeout=120)
    try:
        assert "line" in banner, "no banner within 120 s"
        url = banner["line"].split("risk service on ", 1)[1].split()[0]
        assert url.startswith("http://127.0.0.1:")
        with urllib.request.urlopen(f"{url}/health", timeout=30) as resp:
            health = json.loads(resp.read())
        assert health["mode"] == "score" and health["device"] == "cpu"
        with HttpRiskModel(url, timeout_s=30) as client:
            result = client.estimate(query())
        assert result.valid and 0.0 <= result.risk <= 1.0
    finally:
        proc.send_signal(signal.SIGTERM)
        rc = proc.wait(timeout=30)
    assert rc == 0


def test_embedded_backend_is_served_with_its_numbers():
    try:
        model = server.build_model(parse(["--backend", "embedded"]))
    except (FileNotFoundError, ImportError) as e:
        pytest.skip(f"embedded weights not available: {e}")
    from fixtures_vlm import serve

    from alphaadj_drake.models.prompt import controller_context

    with serve(model) as url, HttpRiskModel(url, timeout_s=30) as client:
        result = client.estimate(query(context=controller_context(0.5, 0.4)))
    assert result.valid and 0.0 <= result.risk <= 1.0
