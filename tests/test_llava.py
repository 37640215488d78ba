"""The LLaVA backend on the offline tiny model: the real transformers code path."""

import os

os.environ["HF_HUB_OFFLINE"] = "1"

import json  # noqa: E402
import logging  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402
from fixtures_vlm import frame, query, tiny_folder, tiny_model  # noqa: E402

from alphaadj_drake.models import llava as llava_mod  # noqa: E402
from alphaadj_drake.models import tiny_llava  # noqa: E402
from alphaadj_drake.models.base import RiskResult  # noqa: E402
from alphaadj_drake.models.llava import SCORE_PREFIX, LlavaRiskModel, to_pil_rgb  # noqa: E402
from alphaadj_drake.models.prompt import controller_context, full_instruction  # noqa: E402

torch.set_num_threads(1)


def test_tiny_is_saved_and_loads_back_through_from_pretrained():
    from transformers import AutoProcessor, LlavaForConditionalGeneration

    folder = tiny_folder()
    for name in ("config.json", "model.safetensors", "tokenizer.json", tiny_llava.MARKER_FILE):
        assert (folder / name).is_file(), name
    model = LlavaForConditionalGeneration.from_pretrained(folder, local_files_only=True)
    processor = AutoProcessor.from_pretrained(folder, local_files_only=True)
    assert model.config.vision_config.hidden_size >= 64
    assert model.config.vision_config.num_hidden_layers >= 2
    inputs = processor(images=to_pil_rgb(frame()), text="USER: <image>\nhi ASSISTANT:",
                       return_tensors="pt")
    n_image_tokens = int((inputs["input_ids"] == model.config.image_token_index).sum())
    assert n_image_tokens == model.config.image_seq_length  # the pitfall DESIGN.md names
    with torch.inference_mode():
        logits = model(**inputs).logits
    assert logits.shape[-1] == len(processor.tokenizer)


def test_ensure_reuses_a_build_and_honours_the_cache_env(tmp_path, monkeypatch):
    monkeypatch.setenv("ALPHAADJ_CACHE", str(tmp_path))
    assert tiny_llava.default_cache_dir() == tmp_path / "tiny-llava"
    folder = tiny_llava.ensure_tiny_llava()
    assert folder == tmp_path / "tiny-llava" and tiny_llava.is_built(folder)
    stamp = (folder / "model.safetensors").stat().st_mtime_ns
    assert tiny_llava.ensure_tiny_llava() == folder
    assert (folder / "model.safetensors").stat().st_mtime_ns == stamp  # not rebuilt
    (folder / tiny_llava.MARKER_FILE).write_text(json.dumps({"version": -1}))
    tiny_llava.ensure_tiny_llava()  # an old build is replaced
    assert tiny_llava.is_built(folder)


def test_tokenizer_keeps_digits_single_and_knows_the_image_token():
    tok = tiny_model("score").processor.tokenizer
    assert len(tok) <= 400
    ids = llava_mod.digit_token_ids(tok)
    assert len(set(ids)) == 10
    assert [tok.decode([i]) for i in ids] == list("0123456789")
    assert tok.convert_tokens_to_ids("<image>") != tok.unk_token_id


def test_prompt_goes_through_the_chat_template_with_the_context():
    model = tiny_model("score")
    context = controller_context(0.123, 0.45)
    inputs = model._inputs(to_pil_rgb(frame()), full_instruction(context), score=True)
    text = model.processor.tokenizer.decode(inputs["input_ids"][0], skip_special_tokens=False)
    assert text.startswith("<s>USER: <image>")
    assert "h_min=0.123" in text and "v=0.45 m/s" in text
    assert text.endswith(f"ASSISTANT: {SCORE_PREFIX}")


@pytest.mark.parametrize("seed", range(6))
def test_score_is_always_in_the_unit_interval(seed):
    model = tiny_model("score")
    result = model.estimate(query(seed=seed, context=controller_context(seed - 2.0, 0.1 * seed)))
    assert result.valid, result.error
    assert 0.0 <= result.risk <= 1.0
    raw = json.loads(result.raw)
    assert abs(sum(raw["digit_probs"]) - 1.0) < 1e-3
    assert result.risk == pytest.approx(np.dot(raw["digit_probs"], np.arange(10)) / 10, abs=1e-3)
    assert set(result.latency_ms) == {"preprocess", "model", "total"}
    assert result.latency_ms["total"] >= result.latency_ms["model"] > 0


def test_score_is_deterministic_and_depends_on_the_image():
    model = tiny_model("score")
    a, b = model.estimate(query(seed=1)), model.estimate(query(seed=1))
    c = model.estimate(query(image=np.full((240, 320, 3), 255, np.uint8)))
    assert a.risk == b.risk
    assert a.risk != c.risk


def test_generate_runs_through_the_real_path():
    model = tiny_model("generate")
    result = model.estimate(query())
    assert isinstance(result, RiskResult)
    assert isinstance(result.raw, str)
    # Random weights rarely write JSON: either way the parser decides, never 0 by default.
    if result.valid:
        assert 0.0 <= result.risk <= 1.0
    else:
        assert result.error == "no_estimate" and result.risk is None
    assert result.latency_ms["model"] > 0


class _ScriptedGenerator:
    """Stands in for the network's generate(): appends a fixed reply to the prompt."""

    def __init__(self, real, reply_ids):
        self.real, self.reply_ids = real, reply_ids
        self.dtype = real.dtype
        self.kwargs = None

    def eval(self):
        return self

    def generate(self, input_ids, **kwargs):
        self.kwargs = kwargs
        return torch.cat([input_ids, torch.tensor([self.reply_ids])], dim=1)


@pytest.mark.parametrize(("reply", "risk"), [('{"risk": 0.7}', 0.7), ("70%", 0.7),
                                             ("no idea", None), ('{"risk": NaN}', None)])
def test_generate_decodes_and_parses_the_new_tokens(reply, risk):
    base = tiny_model("generate")
    tok = base.processor.tokenizer
    scripted = _ScriptedGenerator(base.model, tok.encode(reply, add_special_tokens=False))
    model = LlavaRiskModel(scripted, base.processor, mode="generate", max_new_tokens=5)
    result = model.estimate(query())
    assert result.raw == reply
    assert scripted.kwargs["max_new_tokens"] == 5 and scripted.kwargs["do_sample"] is False
    if risk is None:
        assert not result.valid and result.error == "no_estimate"
    else:
        assert result.valid and result.risk == pytest.approx(risk)


@pytest.mark.parametrize(("image", "error"), [
    (None, "no_image"),
    (np.zeros((10, 10), np.uint8), "bad_image"),
    (np.zeros((10, 10, 3), np.float32), "bad_image"),
    (np.zeros((0, 10, 3), np.uint8), "bad_image"),
    ("not an image", "bad_image"),
])
def test_bad_images_are_invalid_results(image, error):
    q = query()
    q = type(q)(image=image, h_min=q.h_min, speed=q.speed, t_capture=0.0, context=q.context)
    result = tiny_model("score").estimate(q)
    assert not result.valid and result.error.startswith(error)


def test_a_failing_forward_is_reported_not_raised():
    model = LlavaRiskModel.from_folder(tiny_folder(), mode="score")

    def broken(*args, **kwargs):
        raise RuntimeError("boom")

    model.model.forward = broken
    result = model.estimate(query())
    assert not result.valid and result.error.startswith("exception: RuntimeError: boom")


def test_missing_or_mistyped_paths_fail_at_once(tmp_path):
    t0 = time.perf_counter()
    with pytest.raises(FileNotFoundError, match="does not exist"):
        LlavaRiskModel.from_folder(tmp_path / "no-such-model")
    with pytest.raises(FileNotFoundError, match="does not exist"):
        LlavaRiskModel.from_folder("llava-hf/llava-1.5-7b-hf")  # a hub id, not a folder
    (tmp_path / "weights.bin").write_bytes(b"x")
    with pytest.raises(NotADirectoryError):
        LlavaRiskModel.from_folder(tmp_path / "weights.bin")
    with pytest.raises(FileNotFoundError, match="config.json"):
        LlavaRiskModel.from_folder(tmp_path)
    assert time.perf_counter() - t0 < 30  # no hub retries (they take ~140 s)


@pytest.mark.parametrize(("options", "field"), [
    ({"mode": "sample"}, "mode"), ({"quant": "8bit"}, "quant"),
    ({"max_new_tokens": 0}, "max_new_tokens"), ({"dtype": "int3"}, "dtype"),
    ({"device": "tpu"}, "device"),
])
def test_bad_options_name_the_field(options, field):
    with pytest.raises(ValueError, match=field):
        LlavaRiskModel.from_folder(tiny_folder(), **options)


def test_cuda_without_cuda_is_a_clear_error():
    if torch.cuda.is_available():
        pytest.skip("CUDA is present")
    with pytest.raises(ValueError, match="CUDA is not available"):
        LlavaRiskModel.from_folder(tiny_folder(), device="cuda")


def test_4bit_fallback_is_logged_not_silent(monkeypatch, caplog):
    monkeypatch.setattr(llava_mod, "four_bit_config", lambda dtype: (None, "simulated: no bnb"))
    with caplog.at_level(logging.WARNING, logger=llava_mod.__name__):
        model = LlavaRiskModel.from_folder(tiny_folder(), quant="4bit", mode="score")
    assert model.quant is None and model.quant_requested == "4bit"
    assert "simulated: no bnb" in model.describe()["quant_note"]
    assert any("4bit" in r.getMessage() and "Falling back" in r.getMessage()
               for r in caplog.records)
    assert 0.0 <= model.estimate(query()).risk <= 1.0


def test_4bit_on_cpu_runs_or_skips_with_the_reason():
    model = LlavaRiskModel.from_folder(tiny_folder(), quant="4bit", mode="score")
    if model.quant is None:
        pytest.skip(f"bitsandbytes 4-bit is not usable on this CPU: {model.quant_note}")
    import bitsandbytes as bnb

    layers = [m for m in model.model.modules() if isinstance(m, bnb.nn.Linear4bit)]
    assert layers, "4-bit requested and reported, but no Linear4bit layer"
    assert os.environ.get("HF_HUB_OFFLINE") == "1"
    for seed in range(3):
        result = model.estimate(query(seed=seed))
        assert result.valid and 0.0 <= result.risk <= 1.0
    gen = LlavaRiskModel(model.model, model.processor, mode="generate", quant="4bit")
    assert isinstance(gen.estimate(query()), RiskResult)


def test_4bit_that_loads_but_cannot_run_falls_back(monkeypatch, caplog):
    monkeypatch.setattr(LlavaRiskModel, "_smoke_error", lambda self: "simulated kernel error")
    with caplog.at_level(logging.WARNING, logger=llava_mod.__name__):
        model = LlavaRiskModel.from_folder(tiny_folder(), quant="4bit", mode="score")
    if "accelerate" in (model.quant_note or "") or "bitsandbytes" in (model.quant_note or ""):
        pytest.skip(f"4-bit cannot even load here: {model.quant_note}")
    assert model.quant is None
    assert "does not run on cpu (simulated kernel error)" in model.quant_note
    assert any("Falling back" in r.getMessage() for r in caplog.records)
    assert model.estimate(query()).valid
