"""LLaVA-1.5 through transformers: ``LlavaForConditionalGeneration`` + ``AutoProcessor``.

Two modes:
- ``generate`` (the paper's): greedy, strict-JSON generation with a low token budget, then
  the conservative parser.
- ``score``: one forward pass on the prompt followed by the prefix ``{"risk": 0.``; the risk
  is the expected value ``sum_d p(d) * d / 10`` over the next-token digits 0..9 (renormalised
  over the digits), so it is always in [0, 0.9] and there is no decode loop.

Loading is from a local folder only (``local_files_only=True``): the path is checked first,
so a mistyped path fails at once instead of being taken for a hub id. 4-bit NF4 uses
``BitsAndBytesConfig``; bitsandbytes is imported only then, after ``HF_HUB_OFFLINE=1``
(its import looks up the hub otherwise). When 4-bit cannot run, a warning is logged and the
model falls back to full precision; ``describe()`` says so.
"""

from __future__ import annotations

import dataclasses as dc
import importlib.util
import json
import logging
import os
import threading
import time
from pathlib import Path
from typing import Optional, Union

import numpy as np

from alphaadj_drake.models.base import RiskModel, RiskQuery, RiskResult
from alphaadj_drake.models.parse import parse_risk
from alphaadj_drake.models.prompt import full_instruction

log = logging.getLogger(__name__)

MODES = ("generate", "score")
QUANTS = (None, "4bit")
SCORE_PREFIX = '{"risk": 0.'
_DTYPES = {
    "float32": "float32", "fp32": "float32", "float16": "float16", "fp16": "float16",
    "half": "float16", "bfloat16": "bfloat16", "bf16": "bfloat16",
}


def check_options(*, quant=None, mode="generate", max_new_tokens=12) -> None:
    """ValueError naming the field and the allowed values."""
    if quant not in QUANTS:
        raise ValueError(f"quant must be None or '4bit', got {quant!r}")
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    if not isinstance(max_new_tokens, int) or isinstance(max_new_tokens, bool) or max_new_tokens < 1:
        raise ValueError(f"max_new_tokens must be a positive int, got {max_new_tokens!r}")


def check_model_folder(path: Union[str, os.PathLike]) -> Path:
    """The folder as a Path; a clear error if it is missing or holds no model config."""
    if not isinstance(path, (str, os.PathLike)) or not str(path).strip():
        raise ValueError(f"model must be a local folder path, got {path!r}")
    folder = Path(path).expanduser()
    if not folder.exists():
        raise FileNotFoundError(
            f"model folder '{path}' does not exist. Pass a local folder with a llava-hf "
            "checkpoint (config.json, *.safetensors, processor files); hub ids are not "
            "downloaded. Use --backend tiny for the offline test model."
        )
    if not folder.is_dir():
        raise NotADirectoryError(f"model '{path}' is a file; pass the folder that holds it")
    if not (folder / "config.json").is_file():
        raise FileNotFoundError(f"model folder '{path}' has no config.json: not a saved model")
    return folder


def resolve_device(device: Optional[str]) -> str:
    import torch

    if device is None:
        return "cuda" if torch.cuda.is_available() else "cpu"
    device = str(device)
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise ValueError(f"device={device!r} but CUDA is not available; use device='cpu'")
    if not device.startswith(("cuda", "cpu")):
        raise ValueError(f"device must be 'cpu' or 'cuda[:N]', got {device!r}")
    return device


def resolve_dtype(dtype, device: str):
    """float16 on CUDA and float32 on CPU by default; names like 'bf16' are accepted."""
    import torch

    if dtype is None:
        return torch.float16 if device.startswith("cuda") else torch.float32
    if isinstance(dtype, torch.dtype):
        return dtype
    name = _DTYPES.get(str(dtype).lower().replace("torch.", ""))
    if name is None:
        raise ValueError(f"dtype must be one of {sorted(_DTYPES)}, got {dtype!r}")
    return getattr(torch, name)


def digit_token_ids(tokenizer) -> list[int]:
    """Token ids of '0'..'9'; ValueError if a digit is not a single token."""
    ids = []
    for d in "0123456789":
        enc = tokenizer.encode(d, add_special_tokens=False)
        tid = tokenizer.convert_tokens_to_ids(d)
        if tid is None or tid == tokenizer.unk_token_id:
            tid = enc[-1] if len(enc) == 1 else None
        if tid is None:
            raise ValueError(f"tokenizer has no single token for digit {d!r}; use mode='generate'")
        ids.append(int(tid))
    return ids


def four_bit_config(compute_dtype):
    """(BitsAndBytesConfig, None) when 4-bit can be tried, else (None, reason)."""
    os.environ["HF_HUB_OFFLINE"] = "1"  # before bitsandbytes: its import may query the hub
    if importlib.util.find_spec("accelerate") is None:
        return None, "4-bit needs the 'accelerate' package (pip install accelerate)"
    try:
        import bitsandbytes  # noqa: F401
        from transformers import BitsAndBytesConfig
    except Exception as e:
        return None, f"bitsandbytes is not usable here ({type(e).__name__}: {e})"
    return BitsAndBytesConfig(
        load_in_4bit=True, bnb_4bit_quant_type="nf4", bnb_4bit_compute_dtype=compute_dtype
    ), None


def to_pil_rgb(image):
    """An (H, W, 3) uint8 array (or PIL image) as a PIL RGB image; ValueError otherwise."""
    from PIL import Image

    if isinstance(image, Image.Image):
        return image.convert("RGB")
    if not isinstance(image, np.ndarray):
        raise ValueError(f"image must be an (H, W, 3) uint8 array, got {type(image).__name__}")
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8 or min(image.shape[:2]) < 1:
        raise ValueError(f"image must be (H, W, 3) uint8, got {image.shape} {image.dtype}")
    return Image.fromarray(np.ascontiguousarray(image), "RGB")


class LlavaRiskModel(RiskModel):
    """Risk from a LLaVA model and its processor (see the module doc for the two modes)."""

    needs_image = True

    def __init__(self, model, processor, *, mode: str = "generate", max_new_tokens: int = 12,
                 name: str = "llava", device: str = "cpu", quant: Optional[str] = None,
                 quant_requested: Optional[str] = None, quant_note: Optional[str] = None,
                 source: Optional[str] = None):
        check_options(quant=quant, mode=mode, max_new_tokens=max_new_tokens)
        self.model = model.eval()
        self.processor = processor
        self.mode = mode
        self.max_new_tokens = max_new_tokens
        self.name = name
        self.device = device
        self.quant = quant
        self.quant_requested = quant_requested
        self.quant_note = quant_note
        self.source = source
        self._lock = threading.Lock()  # one inference at a time per model
        tok = processor.tokenizer
        self._pad_id = tok.pad_token_id if tok.pad_token_id is not None else tok.eos_token_id
        self._digit_ids = digit_token_ids(tok) if mode == "score" else None

    # ---- construction -------------------------------------------------------------------
    @classmethod
    def from_folder(cls, path, *, quant: Optional[str] = None, mode: str = "generate",
                    dtype=None, device: Optional[str] = None, max_new_tokens: int = 12,
                    name: Optional[str] = None) -> LlavaRiskModel:
        """Load a llava-hf folder (offline). Errors name the field and the fix."""
        check_options(quant=quant, mode=mode, max_new_tokens=max_new_tokens)
        folder = check_model_folder(path)
        device = resolve_device(device)
        torch_dtype = resolve_dtype(dtype, device)
        from transformers import AutoProcessor, LlavaForConditionalGeneration

        processor = AutoProcessor.from_pretrained(folder, local_files_only=True)

        def load(quantization_config=None):
            if quantization_config is None:
                return LlavaForConditionalGeneration.from_pretrained(
                    folder, local_files_only=True, dtype=torch_dtype).to(device)
            placement = {"device_map": {"": device}} if device.startswith("cuda") else {}
            return LlavaForConditionalGeneration.from_pretrained(
                folder, local_files_only=True, dtype=torch_dtype,
                quantization_config=quantization_config, **placement)

        def wrap(model, quant_used, note):
            return cls(model, processor, mode=mode, max_new_tokens=max_new_tokens,
                       name=name or folder.name, device=device, quant=quant_used,
                       quant_requested=quant, quant_note=note, source=str(folder))

        if quant != "4bit":
            return wrap(load(), None, None)
        qconfig, note = four_bit_config(torch_dtype)
        self = None
        if qconfig is not None:
            try:
                self = wrap(load(qconfig), "4bit", None)
            except Exception as e:
                note = f"4-bit load failed ({type(e).__name__}: {e})"
        if self is not None and not device.startswith("cuda"):
            error = self._smoke_error()  # CPU 4-bit works only for layers >= 64 wide
            if error is not None:
                note, self = f"4-bit does not run on {device} ({error})", None
        if self is None:
            log.warning("quant='4bit' was asked for but is not used: %s. Falling back to %s "
                        "on %s.", note, str(torch_dtype).replace("torch.", ""), device)
            self = wrap(load(), None, note)
        return self

    @classmethod
    def tiny(cls, *, folder=None, **options) -> LlavaRiskModel:
        """The offline tiny LLaVA, built into the cache folder on first use."""
        from alphaadj_drake.models.tiny_llava import ensure_tiny_llava

        check_options(**{k: options[k] for k in ("quant", "mode", "max_new_tokens") if k in options})
        options.setdefault("name", "tiny-llava")
        return cls.from_folder(ensure_tiny_llava(folder), **options)

    def _smoke_error(self) -> Optional[str]:
        """None if one forward pass runs, else the error text."""
        try:
            frame = np.zeros((8, 8, 3), np.uint8)
            import torch

            with torch.inference_mode():
                logits = self.model(**self._inputs(to_pil_rgb(frame), "risk?", False)).logits
            if not torch.isfinite(logits.float()).all():
                return "non-finite logits"
            return None
        except Exception as e:
            return f"{type(e).__name__}: {e}"

    # ---- inference ----------------------------------------------------------------------
    def _inputs(self, image, instruction: str, score: bool):
        conversation = [{"role": "user",
                         "content": [{"type": "image"}, {"type": "text", "text": instruction}]}]
        text = self.processor.apply_chat_template(conversation, add_generation_prompt=True)
        if score:
            text = f"{text} {SCORE_PREFIX}"
        inputs = self.processor(images=image, text=text, return_tensors="pt")
        return inputs.to(self.device, dtype=self.model.dtype)

    def _generate(self, inputs) -> RiskResult:
        out = self.model.generate(**inputs, max_new_tokens=self.max_new_tokens, do_sample=False,
                                  pad_token_id=self._pad_id)
        new_tokens = out[0, inputs["input_ids"].shape[1]:]
        raw = self.processor.tokenizer.decode(new_tokens, skip_special_tokens=True)
        parsed = parse_risk(raw)
        if not parsed.valid:
            return RiskResult.invalid("no_estimate", raw)
        return RiskResult.ok(parsed.risk, raw)

    def _score(self, inputs) -> RiskResult:
        import torch

        logits = self.model(**inputs).logits[0, -1].float()
        probs = torch.softmax(logits, dim=-1)
        digit_p = probs[self._digit_ids].cpu().double().numpy()
        mass = float(digit_p.sum())
        if not np.isfinite(mass) or mass <= 0.0:
            return RiskResult.invalid("no_estimate", f"digit mass {mass}")
        digit_p = digit_p / mass
        risk = float(np.dot(digit_p, np.arange(10)) / 10.0)
        raw = json.dumps({"risk": round(risk, 4), "digit_mass": round(mass, 4),
                          "digit_probs": [round(float(p), 4) for p in digit_p]})
        return RiskResult.ok(risk, raw)

    def estimate(self, query: RiskQuery) -> RiskResult:
        t0 = time.perf_counter()
        ms = lambda a, b: round((b - a) * 1e3, 3)  # noqa: E731
        if query.image is None:
            return RiskResult.invalid("no_image: this backend needs an RGB frame")
        try:
            image = to_pil_rgb(query.image)
        except ValueError as e:
            return RiskResult.invalid(f"bad_image: {e}")
        try:
            import torch

            score = self.mode == "score"
            inputs = self._inputs(image, full_instruction(query.context), score)
            t1 = time.perf_counter()
            with self._lock:
                with torch.inference_mode():
                    result = self._score(inputs) if score else self._generate(inputs)
                if self.device.startswith("cuda"):
                    torch.cuda.synchronize()
            t2 = time.perf_counter()
        except Exception as e:  # reported, never raised
            return RiskResult.invalid(f"exception: {type(e).__name__}: {e}",
                                      latency_ms={"total": ms(t0, time.perf_counter())})
        latency = {"preprocess": ms(t0, t1), "model": ms(t1, t2), "total": ms(t0, t2)}
        return dc.replace(result, latency_ms=latency)

    def describe(self) -> dict:
        return {
            "name": self.name, "needs_image": True, "backend": "llava", "mode": self.mode,
            "device": self.device, "dtype": str(self.model.dtype).replace("torch.", ""),
            "quant": self.quant, "quant_requested": self.quant_requested,
            "quant_note": self.quant_note, "max_new_tokens": self.max_new_tokens,
            "source": self.source,
        }

    def close(self) -> None:
        self.model = None
        if self.device.startswith("cuda"):
            import torch

            torch.cuda.empty_cache()

