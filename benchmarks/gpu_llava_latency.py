"""p50 end-to-end latency of the LLaVA-1.5-7B architecture on one GPU, random weights.

Latency depends on the architecture, not on the weight values, so no download is needed:
the LLaVA-1.5-7B config is written here (CLIP ViT-L/14 at 336 px + a Llama-2-7B / Vicuna
text model, 576 image tokens), initialised at random in fp16 on the GPU, saved to a
temporary folder with ``save_pretrained`` and served by the project's own
``LlavaRiskModel`` (the same code as ``alphaadj serve --backend llava``). For each of
{fp16, 4-bit NF4} x {generate, score} it prints the p50 (and p95) latency of one 320x240
frame: in-process (preprocess + model) and over HTTP through ``/risk`` (PNG, loopback).

The tokenizer is the project's locally trained BPE (word-level on the prompt), giving a
text length close to Llama's; the count is printed. Random weights rarely emit EOS, so
``generate`` runs the full ``--max-new-tokens`` budget (a worst case).

    python benchmarks/gpu_llava_latency.py            # needs CUDA; ~3-4 min, ~20 GB disk
    python benchmarks/gpu_llava_latency.py --smoke    # same pipeline, tiny sizes, on CPU

Without CUDA (and without --smoke) it prints a message and exits 0.
4-bit needs ``bitsandbytes`` and ``accelerate``; where ``accelerate`` is missing and cannot be
installed on the GPU machine, ``pip install --target .gpu_deps accelerate`` beside the
checkout, bring that folder along and run with ``PYTHONPATH=.gpu_deps``; otherwise the
4-bit rows say "4-bit not used" and why.
"""

from __future__ import annotations

import argparse
import gc
import os
import shutil
import sys
import tempfile
import time

os.environ.setdefault("HF_HUB_OFFLINE", "1")  # before transformers/bitsandbytes

import numpy as np  # noqa: E402

# LLaVA-1.5-7B (llava-hf/llava-1.5-7b-hf): vision tower and language model sizes.
LLAVA_7B_VISION = dict(hidden_size=1024, intermediate_size=4096, num_hidden_layers=24,
                       num_attention_heads=16, projection_dim=768, hidden_act="quick_gelu",
                       layer_norm_eps=1e-5)
LLAVA_7B_TEXT = dict(hidden_size=4096, intermediate_size=11008, num_hidden_layers=32,
                     num_attention_heads=32, num_key_value_heads=32,
                     max_position_embeddings=4096, rms_norm_eps=1e-5, hidden_act="silu")
LLAVA_7B_VOCAB = 32064
IMAGE_SIZE, PATCH_SIZE = 336, 14

# --smoke: the same pipeline at toy sizes (CPU), to check the script end to end.
SMOKE_VISION = dict(hidden_size=64, intermediate_size=128, num_hidden_layers=2,
                    num_attention_heads=2, projection_dim=64)
SMOKE_TEXT = dict(hidden_size=64, intermediate_size=128, num_hidden_layers=2,
                  num_attention_heads=2, num_key_value_heads=2, max_position_embeddings=2048)


def frame_320x240() -> np.ndarray:
    y, x = np.mgrid[0:240, 0:320]
    img = np.stack([x * 255 // 319, y * 255 // 239, (x + y) * 255 // 558], axis=-1)
    img[80:200, 60:140] = (200, 40, 40)
    return img.astype(np.uint8)


def build_folder(folder: str, smoke: bool, device: str) -> dict:
    """Write a random-weight LLaVA (7B or smoke size) + processor to ``folder``."""
    import torch
    from transformers import LlavaForConditionalGeneration

    from alphaadj_drake.models import tiny_llava

    processor = tiny_llava.build_processor(image_size=IMAGE_SIZE, patch_size=PATCH_SIZE,
                                           vocab_size=4000)
    config = tiny_llava.build_config(
        processor, vision=SMOKE_VISION if smoke else LLAVA_7B_VISION,
        text=SMOKE_TEXT if smoke else LLAVA_7B_TEXT, image_size=IMAGE_SIZE,
        patch_size=PATCH_SIZE)
    if not smoke:
        config.text_config.vocab_size = LLAVA_7B_VOCAB  # the real embedding / lm_head size
    dtype = torch.float32 if smoke else torch.float16
    torch.manual_seed(0)
    t0 = time.perf_counter()
    previous = torch.get_default_dtype()
    torch.set_default_dtype(dtype)
    try:
        with torch.device(device):
            model = LlavaForConditionalGeneration(config)
    finally:
        torch.set_default_dtype(previous)
    n_params = sum(p.numel() for p in model.parameters())
    model.save_pretrained(folder)
    processor.save_pretrained(folder)
    seconds = time.perf_counter() - t0
    del model
    gc.collect()
    if device == "cuda":
        torch.cuda.empty_cache()
    return {"params": n_params, "build_s": seconds}


def measure(model, runs: int, warmup: int) -> dict:
    """p50/p95 in-process and over HTTP for one 320x240 frame."""
    from alphaadj_drake.models.base import RiskQuery
    from alphaadj_drake.models.http_client import HttpRiskModel
    from alphaadj_drake.models.prompt import controller_context
    from alphaadj_drake.models.server import ServerThread, make_app

    image = frame_320x240()

    def q(i):
        return RiskQuery(image=image, h_min=0.3, speed=0.4, t_capture=0.5 * i,
                         context=controller_context(0.3 + 0.001 * i, 0.4))

    local, pre, mdl = [], [], []
    for i in range(warmup + runs):
        r = model.estimate(q(i))
        if r.error and r.error != "no_estimate":
            raise RuntimeError(f"estimate failed: {r.error}")
        if i >= warmup:
            local.append(r.latency_ms["total"])
            pre.append(r.latency_ms["preprocess"])
            mdl.append(r.latency_ms["model"])
    http = []
    with ServerThread(make_app(model)) as server:
        client = HttpRiskModel(server.url, timeout_s=120.0)
        for i in range(warmup + runs):
            t0 = time.perf_counter()
            r = client.estimate(q(i))
            if r.error and r.error != "no_estimate":
                raise RuntimeError(f"HTTP estimate failed: {r.error}")
            if i >= warmup:
                http.append((time.perf_counter() - t0) * 1e3)
        client.close()
    return {"p50": np.median(local), "p95": np.percentile(local, 95),
            "pre": np.median(pre), "model": np.median(mdl),
            "http_p50": np.median(http), "http_p95": np.percentile(http, 95)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="LLaVA-1.5-7B architecture latency on a GPU")
    ap.add_argument("--smoke", action="store_true", help="toy sizes on CPU (checks the script)")
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--max-new-tokens", type=int, default=12)
    ap.add_argument("--precisions", nargs="+", default=["fp16", "4bit"],
                    choices=["fp16", "4bit"])
    ap.add_argument("--modes", nargs="+", default=["generate", "score"],
                    choices=["generate", "score"])
    ap.add_argument("--workdir", default=None, help="where to write the random checkpoint")
    args = ap.parse_args(argv)

    import torch

    if not args.smoke and not torch.cuda.is_available():
        print("gpu_llava_latency: no CUDA device here, nothing measured. Run it on a GPU "
              "machine (python benchmarks/gpu_llava_latency.py), or add --smoke to check the "
              "pipeline at toy sizes on CPU.")
        return 0
    device = "cpu" if args.smoke else "cuda"
    if args.smoke:
        torch.set_num_threads(1)
    else:
        print(f"device: {torch.cuda.get_device_name(0)}, torch {torch.__version__}")
    from transformers.utils import logging as hf_logging

    from alphaadj_drake.models.llava import LlavaRiskModel
    from alphaadj_drake.models.prompt import controller_context, full_instruction

    hf_logging.disable_progress_bar()
    workdir = tempfile.mkdtemp(prefix="llava7b-random-", dir=args.workdir)
    try:
        info = build_folder(workdir, args.smoke, device)
        print(f"architecture: {'smoke (toy sizes)' if args.smoke else 'LLaVA-1.5-7B'}, "
              f"{info['params'] / 1e9:.2f} B parameters, random weights, built and saved in "
              f"{info['build_s']:.0f} s")
        print(f"{'precision':9s} {'mode':9s} {'p50 ms':>8s} {'p95 ms':>8s} {'preproc':>8s} "
              f"{'model':>8s} {'HTTP p50':>9s} {'HTTP p95':>9s}  GPU mem")
        first = True
        for precision in args.precisions:
            quant = "4bit" if precision == "4bit" else None
            t0 = time.perf_counter()
            base = LlavaRiskModel.from_folder(workdir, quant=quant, dtype=None if args.smoke
                                              else "float16", device=device)
            load_s = time.perf_counter() - t0
            if quant and base.quant is None:
                print(f"{precision:9s} 4-bit not used: {base.quant_note}")
                base.close()
                continue
            label = f"{precision}" + (f"({base.describe()['dtype']})" if args.smoke else "")
            if first:
                tok = base.processor.tokenizer
                n_text = len(tok(full_instruction(controller_context(0.3, 0.4)))["input_ids"])
                print(f"prompt: {n_text} text tokens + {base.model.config.image_seq_length} "
                      f"image tokens; generate budget {args.max_new_tokens} tokens")
                first = False
            for mode in args.modes:
                model = LlavaRiskModel(base.model, base.processor, mode=mode,
                                       max_new_tokens=args.max_new_tokens, device=device,
                                       quant=base.quant, name=f"llava-7b-{precision}")
                if device == "cuda":
                    torch.cuda.reset_peak_memory_stats()
                s = measure(model, args.runs, args.warmup)
                mem = (f"{torch.cuda.max_memory_allocated() / 2**30:.1f} GiB"
                       if device == "cuda" else "-")
                print(f"{label:9s} {mode:9s} {s['p50']:8.1f} {s['p95']:8.1f} "
                      f"{s['pre']:8.1f} {s['model']:8.1f} {s['http_p50']:9.1f} "
                      f"{s['http_p95']:9.1f}  {mem} (load {load_s:.0f} s)", flush=True)
            base.close()
            del base, model
            gc.collect()
            if device == "cuda":
                torch.cuda.empty_cache()
    finally:
        shutil.rmtree(workdir, ignore_errors=True)
    print("paper, for scale: 695 ms mean round trip, LLaVA-1.5-7B 4-bit, RTX 6000 Ada")
    return 0


if __name__ == "__main__":
    sys.exit(main())
