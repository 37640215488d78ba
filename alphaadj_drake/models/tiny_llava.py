"""A tiny LLaVA built offline: the real LLaVA code path on random weights, in about 2 s.

What is built (then written with ``save_pretrained`` and read back with ``from_pretrained``,
exactly like the real llava-hf folders):
- a byte-level BPE tokenizer trained with ``tokenizers`` on the project's prompt text
  (vocabulary about 300, digits always single tokens as in Llama), ``<image>`` added, wrapped
  in ``PreTrainedTokenizerFast``;
- ``CLIPImageProcessor`` (32x32 input) and ``LlavaProcessor`` with a LLaVA-1.5 chat template
  (``USER: <image>\\n... ASSISTANT:``);
- CLIP vision (2 layers, width 64) + Llama text (2 layers, width 64) configs. Width >= 64
  keeps bitsandbytes 4-bit usable on CPU; 2 vision layers allow ``vision_feature_layer=-2``.

Pitfalls handled: ``num_additional_image_tokens=1`` on the processor (the CLS token) and
``image_seq_length`` in the config matching the processor's image-token count.

The cache folder is ``$ALPHAADJ_CACHE/tiny-llava``, default ``~/.cache/alphaadj/tiny-llava``.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Optional, Union

from alphaadj_drake.models.prompt import BASE_INSTRUCTION, CONTROLLER_INSTRUCTION

TINY_BUILD_VERSION = 1
MARKER_FILE = "alphaadj_tiny.json"

IMAGE_SIZE = 32
PATCH_SIZE = 8
WIDTH = 64
VOCAB_SIZE = 300
IMAGE_TOKEN = "<image>"
SPECIAL_TOKENS = ["<unk>", "<s>", "</s>", "<pad>"]

# The LLaVA-1.5 conversation format: "USER: <image>\n<text> ASSISTANT:".
CHAT_TEMPLATE = (
    "{% for message in messages %}"
    "{% if message['role'] != 'system' %}{{ message['role'].upper() + ': ' }}{% endif %}"
    "{% for part in message['content'] if part['type'] == 'image' %}{{ '<image>\n' }}{% endfor %}"
    "{% for part in message['content'] if part['type'] == 'text' %}{{ part['text'] + ' ' }}"
    "{% endfor %}"
    "{% endfor %}"
    "{% if add_generation_prompt %}{{ 'ASSISTANT:' }}{% endif %}"
)


def default_cache_dir() -> Path:
    """Where ``tiny`` lives: ``$ALPHAADJ_CACHE/tiny-llava`` or ``~/.cache/alphaadj/tiny-llava``."""
    root = os.environ.get("ALPHAADJ_CACHE")
    base = Path(root).expanduser() if root else Path.home() / ".cache" / "alphaadj"
    return base / "tiny-llava"


def _training_corpus() -> list[str]:
    """Text the tokenizer is trained on: the prompts, the chat roles, JSON risk replies."""
    lines = [BASE_INSTRUCTION, "USER: ASSISTANT:"]
    for i in range(20):
        h, v, r = 0.25 * i - 1.0, 0.05 * i, i / 20
        lines.append(CONTROLLER_INSTRUCTION.format(h_min=f"{h:.3f}", v=f"{v:.2f}"))
        lines.append(f'{{"risk": {r:.2f}}}')
    return lines


def build_tokenizer(vocab_size: int = VOCAB_SIZE):
    """A byte-level BPE tokenizer with single-digit tokens and an ``<image>`` special token."""
    from tokenizers import Tokenizer, decoders, models, pre_tokenizers, processors, trainers
    from transformers import PreTrainedTokenizerFast

    tok = Tokenizer(models.BPE())
    tok.pre_tokenizer = pre_tokenizers.Sequence(
        [pre_tokenizers.Digits(individual_digits=True),
         pre_tokenizers.ByteLevel(add_prefix_space=False)]
    )
    tok.decoder = decoders.ByteLevel()
    trainer = trainers.BpeTrainer(
        vocab_size=vocab_size,
        special_tokens=SPECIAL_TOKENS,
        initial_alphabet=pre_tokenizers.ByteLevel.alphabet(),
        show_progress=False,
    )
    tok.train_from_iterator(_training_corpus(), trainer)
    bos = tok.token_to_id("<s>")
    tok.post_processor = processors.TemplateProcessing(
        single="<s> $A", pair="<s> $A <s> $B", special_tokens=[("<s>", bos)]
    )
    fast = PreTrainedTokenizerFast(
        tokenizer_object=tok, bos_token="<s>", eos_token="</s>", unk_token="<unk>",
        pad_token="<pad>",
    )
    fast.add_special_tokens({"additional_special_tokens": [IMAGE_TOKEN]})
    return fast


def _image_processor(image_size: int):
    try:  # the torchvision backend when installed, else the PIL one (same numbers)
        import torchvision  # noqa: F401
        from transformers import CLIPImageProcessor as Processor
    except ImportError:
        from transformers.models.clip.image_processing_pil_clip import (
            CLIPImageProcessorPil as Processor,
        )
    return Processor(
        size={"shortest_edge": image_size}, crop_size={"height": image_size, "width": image_size}
    )


def build_processor(*, image_size: int = IMAGE_SIZE, patch_size: int = PATCH_SIZE,
                    vocab_size: int = VOCAB_SIZE):
    """The ``LlavaProcessor`` (tokenizer + CLIP image processor + chat template)."""
    from transformers import LlavaProcessor

    return LlavaProcessor(
        image_processor=_image_processor(image_size),
        tokenizer=build_tokenizer(vocab_size),
        patch_size=patch_size,
        vision_feature_select_strategy="default",
        chat_template=CHAT_TEMPLATE,
        num_additional_image_tokens=1,  # CLIP's CLS token; "default" strategy drops it again
    )


def image_seq_length(image_size: int, patch_size: int) -> int:
    """Image tokens per frame with the "default" strategy (patches, CLS dropped)."""
    return (image_size // patch_size) ** 2


def build_config(processor, *, vision: dict, text: dict, image_size: int, patch_size: int):
    """A ``LlavaConfig`` whose token ids and image-token count match ``processor``."""
    from transformers import CLIPVisionConfig, LlamaConfig, LlavaConfig

    tok = processor.tokenizer
    vision_config = CLIPVisionConfig(image_size=image_size, patch_size=patch_size, **vision)
    text_config = LlamaConfig(
        vocab_size=len(tok), bos_token_id=tok.bos_token_id, eos_token_id=tok.eos_token_id,
        pad_token_id=tok.pad_token_id, **text,
    )
    return LlavaConfig(
        vision_config=vision_config,
        text_config=text_config,
        image_token_index=tok.convert_tokens_to_ids(IMAGE_TOKEN),
        vision_feature_layer=-2,
        vision_feature_select_strategy="default",
        image_seq_length=image_seq_length(image_size, patch_size),
        projector_hidden_act="gelu",
    )


def build_tiny_llava(folder: Union[str, Path], *, seed: int = 0) -> Path:
    """Build the tiny LLaVA (random weights, seeded) and save it to ``folder``."""
    import torch
    from transformers import LlavaForConditionalGeneration
    from transformers.utils import logging as hf_logging

    folder = Path(folder)
    processor = build_processor()
    config = build_config(
        processor,
        vision=dict(hidden_size=WIDTH, intermediate_size=2 * WIDTH, num_hidden_layers=2,
                    num_attention_heads=2, projection_dim=WIDTH),
        text=dict(hidden_size=WIDTH, intermediate_size=2 * WIDTH, num_hidden_layers=2,
                  num_attention_heads=2, num_key_value_heads=2, max_position_embeddings=2048),
        image_size=IMAGE_SIZE, patch_size=PATCH_SIZE,
    )
    torch.manual_seed(seed)
    model = LlavaForConditionalGeneration(config)
    hf_logging.disable_progress_bar()
    model.save_pretrained(folder)
    processor.save_pretrained(folder)
    marker = {"version": TINY_BUILD_VERSION, "seed": seed, "width": WIDTH,
              "image_size": IMAGE_SIZE, "patch_size": PATCH_SIZE, "vocab_size": len(processor.tokenizer)}
    (folder / MARKER_FILE).write_text(json.dumps(marker, indent=1))
    return folder


def is_built(folder: Union[str, Path]) -> bool:
    """True if ``folder`` holds a tiny LLaVA of the current build version."""
    try:
        marker = json.loads((Path(folder) / MARKER_FILE).read_text())
    except (OSError, ValueError):
        return False
    return marker.get("version") == TINY_BUILD_VERSION


def ensure_tiny_llava(folder: Optional[Union[str, Path]] = None) -> Path:
    """The tiny LLaVA folder, built on first use. Safe when several processes race."""
    folder = Path(folder).expanduser() if folder else default_cache_dir()
    if is_built(folder):
        return folder
    folder.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=".tiny-llava-", dir=folder.parent))
    try:
        build_tiny_llava(staging)
        if folder.exists() and not is_built(folder):
            shutil.rmtree(folder, ignore_errors=True)  # an old or broken build
        try:
            os.replace(staging, folder)
        except OSError:
            if not is_built(folder):  # lost a race to a broken folder: report it
                raise
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return folder
