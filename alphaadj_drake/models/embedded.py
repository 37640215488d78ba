"""The embedded RGB risk model: a small CNN that runs anywhere, the default ``--risk embedded``.

It reads the egocentric frame (any size, area-downsampled inside the model to
96x72) and the controller's context (h_min in m^2, speed v in m/s) and returns
r in [0, 1]. It is trained on frames of procedural training layouts (never the evaluation
scenes), labelled with the privileged, future-aware
:func:`alphaadj_drake.models.oracle.predictive_risk` (see ``alphaadj_drake.training``), and
ships in ``models/weights/embedded_risk.safetensors`` (model card: ``embedded_risk.md``).

The weights file is a safetensors state dict whose metadata names the
architecture and its version; :meth:`EmbeddedRiskModel.load` checks both and
raises a clear error for a missing, truncated or incompatible file.
"""

from __future__ import annotations

import json
import math
import os
import time
from pathlib import Path
from typing import Optional, Union

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from alphaadj_drake.models.base import RiskModel, RiskQuery, RiskResult

ARCH = "alphaadj-risknet"
ARCH_VERSION = "2"
INPUT_H, INPUT_W = 72, 96           # the model's own resolution (4:3, like the camera)
WIDTHS = (16, 32, 48, 64)           # channels of the four stride-2 conv blocks
HIDDEN = 64
DROPOUT = 0.2
N_CONTEXT = 3
H_FAR = 25.0                        # m^2: h_min beyond this (or inf / NaN) reads as "far"
V_REF = 0.5                         # m/s: speed scale of the context
WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"
DEFAULT_WEIGHTS = WEIGHTS_DIR / "embedded_risk.safetensors"
RETRAIN_HINT = ("retrain it with `alphaadj train-risk --data DIR --out FILE`, or omit the path "
                "to use the shipped weights")


def _conv_block(c_in: int, c_out: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(c_in, c_out, 3, stride=2, padding=1, bias=False),
                         nn.BatchNorm2d(c_out), nn.ReLU(inplace=True))


class RiskNet(nn.Module):
    """Four stride-2 conv blocks, a flattened spatial map (where in the view matters), then an
    MLP that also reads the context.

    Two logits per frame: the hazard's size ``a`` and a gate ``b`` (is there any hazard at
    all?); r = sigmoid(a) sigmoid(b). The gate, trained on label > 0, keeps the many
    hazard-free frames below every hazardous one.
    """

    def __init__(self):
        super().__init__()
        chans = (3,) + WIDTHS
        self.features = nn.Sequential(*[_conv_block(a, b) for a, b in zip(chans[:-1], chans[1:], strict=True)])
        fh, fw = INPUT_H, INPUT_W
        for _ in WIDTHS:
            fh, fw = (fh + 1) // 2, (fw + 1) // 2
        self.dropout = nn.Dropout(DROPOUT)     # training only; no weights
        self.embed = nn.Linear(WIDTHS[-1] * fh * fw, HIDDEN)
        self.head = nn.Sequential(nn.Linear(HIDDEN + N_CONTEXT, HIDDEN), nn.ReLU(inplace=True),
                                  nn.Linear(HIDDEN, 2))

    def embedding(self, images_u8: torch.Tensor) -> torch.Tensor:
        """images_u8 (N, 3, INPUT_H, INPUT_W) uint8 -> (N, HIDDEN): what the image tells the head."""
        x = images_u8.float() * (1.0 / 255.0) - 0.5
        x = self.features(x).flatten(1)
        return F.relu(self.embed(self.dropout(x)))

    def head_logits(self, embedding: torch.Tensor, context: torch.Tensor) -> torch.Tensor:
        return self.head(torch.cat([embedding, context], dim=1))

    def logits(self, images_u8: torch.Tensor, context: torch.Tensor) -> torch.Tensor:
        """images_u8 (N, 3, INPUT_H, INPUT_W) uint8, context (N, N_CONTEXT) -> (N, 2): a, b."""
        return self.head_logits(self.embedding(images_u8), context)

    @staticmethod
    def risk_from_logits(logits: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(logits[:, 0]) * torch.sigmoid(logits[:, 1])

    def forward(self, images_u8: torch.Tensor, context: torch.Tensor) -> torch.Tensor:
        """The risk r in (0, 1), shape (N,)."""
        return self.risk_from_logits(self.logits(images_u8, context))


def preprocess_images(images: np.ndarray) -> torch.Tensor:
    """(N, H, W, 3|4) or (H, W, 3|4) uint8 RGB(A) -> (N, 3, INPUT_H, INPUT_W) uint8 (area resize).

    Training and inference share this, so the model sees the same pixels in both.
    """
    arr = np.asarray(images)
    if arr.ndim == 3:
        arr = arr[None]
    x = torch.from_numpy(np.ascontiguousarray(arr[..., :3])).permute(0, 3, 1, 2).float()
    h, w = x.shape[-2:]
    if (h, w) != (INPUT_H, INPUT_W):
        k = h // INPUT_H
        if h == k * INPUT_H and w == k * INPUT_W:
            x = F.avg_pool2d(x, k)  # the same area mean, ~1.5x faster than interpolate's
        else:
            x = F.interpolate(x, size=(INPUT_H, INPUT_W), mode="area")
    return x.round_().clamp_(0, 255).to(torch.uint8)


def context_features(h_min, speed) -> torch.Tensor:
    """(h_min m^2, v m/s), scalars or arrays -> (N, N_CONTEXT) float32.

    h_min is squashed at two scales (tanh(h/2), tanh(h/10)); inf and NaN (no
    obstacle / unknown) read as H_FAR. Speed is clipped to [0, 2 V_REF].
    """
    h = np.atleast_1d(np.asarray(h_min, dtype=np.float64))
    v = np.atleast_1d(np.asarray(speed, dtype=np.float64))
    h = np.clip(np.nan_to_num(h, nan=H_FAR, posinf=H_FAR, neginf=-H_FAR), -H_FAR, H_FAR)
    v = np.clip(np.nan_to_num(v, nan=0.0), 0.0, 2.0 * V_REF) / V_REF
    feats = np.stack([np.tanh(h / 2.0), np.tanh(h / 10.0), v], axis=1)
    return torch.from_numpy(feats.astype(np.float32))


def weights_metadata(extra: Optional[dict] = None) -> dict:
    """The safetensors metadata (str -> str) that marks a compatible weights file."""
    meta = {"arch": ARCH, "arch_version": ARCH_VERSION, "input_hw": f"{INPUT_H}x{INPUT_W}",
            "widths": json.dumps(list(WIDTHS)), "hidden": str(HIDDEN),
            "n_context": str(N_CONTEXT)}
    for k, v in (extra or {}).items():
        meta[str(k)] = v if isinstance(v, str) else json.dumps(v)
    return meta


def save_weights(net: RiskNet, path: Union[str, Path], extra_metadata: Optional[dict] = None):
    """Write ``net``'s state dict (float32) and the compatibility metadata."""
    from safetensors.torch import save_file

    state = {k: v.detach().to(torch.float32).contiguous() for k, v in net.state_dict().items()
             if v.is_floating_point()}
    save_file(state, str(path), metadata=weights_metadata(extra_metadata))
    os.chmod(path, 0o644)      # safetensors writes 0600; shipped weights must be world-readable


def load_net(path: Union[str, Path, None] = None) -> tuple[RiskNet, dict]:
    """Load and check a weights file -> (net in eval mode, metadata).

    FileNotFoundError for a missing file; ValueError, naming the file and the
    fix, for a truncated, corrupt or incompatible one.
    """
    from safetensors import safe_open

    path = Path(path) if path is not None else DEFAULT_WEIGHTS
    if not path.is_file():
        raise FileNotFoundError(
            f"embedded risk weights {str(path)!r} do not exist; {RETRAIN_HINT}")
    try:
        with safe_open(str(path), framework="pt") as f:
            meta = dict(f.metadata() or {})
            state = {k: f.get_tensor(k) for k in f.keys()}
    except Exception as e:  # safetensors raises its own error types for bad headers / sizes
        raise ValueError(f"embedded risk weights {str(path)!r} are truncated or not a "
                         f"safetensors file ({type(e).__name__}: {e}); {RETRAIN_HINT}") from None
    want = weights_metadata()
    for key in ("arch", "arch_version", "input_hw", "widths", "hidden", "n_context"):
        if meta.get(key) != want[key]:
            raise ValueError(
                f"embedded risk weights {str(path)!r} are incompatible: metadata {key}="
                f"{meta.get(key)!r}, this code needs {want[key]!r}; {RETRAIN_HINT}")
    net = RiskNet()
    try:
        net.load_state_dict(state, strict=False)
        missing = [k for k, v in net.state_dict().items()
                   if v.is_floating_point() and k not in state]
        unexpected = sorted(set(state) - set(net.state_dict()))
        if missing or unexpected:
            raise RuntimeError(f"missing tensors {missing[:4]}, unexpected {unexpected[:4]}")
    except RuntimeError as e:
        raise ValueError(f"embedded risk weights {str(path)!r} do not fit the network "
                         f"({e}); {RETRAIN_HINT}") from None
    if not all(torch.isfinite(v).all() for v in state.values()):
        raise ValueError(f"embedded risk weights {str(path)!r} hold NaN or inf; {RETRAIN_HINT}")
    net.eval()
    return net, meta


class EmbeddedRiskModel(RiskModel):
    """The small RGB + context CNN as a :class:`RiskModel` (in-process, CPU, deterministic)."""

    name = "embedded"
    needs_image = True
    # Rendered at the network's input size, which is the size it is trained at: no resize, a
    # ~30% faster loop with frames than at 192x144 (the previous, 320x240-trained model lost no
    # accuracy at 96x72).
    image_size = (INPUT_W, INPUT_H)
    runs_inline = True   # 1.6 ms of mostly GIL-held work: a thread slowed the loop by ~20%

    def __init__(self, net: RiskNet, metadata: dict, path: Path, *, num_threads: int = 1):
        self.net = net.eval()
        self.metadata = metadata
        self.path = Path(path)
        self.num_threads = int(num_threads)

    @classmethod
    def load(cls, path: Union[str, Path, None] = None, *, num_threads: int = 1
             ) -> EmbeddedRiskModel:
        """Load the shipped weights (path None) or a given .safetensors file.

        Sets torch's intra-op threads to ``num_threads`` (a process-wide
        setting; 1 keeps the model off the control loop's core).
        """
        if not isinstance(num_threads, int) or num_threads < 1:
            raise ValueError(f"num_threads must be an int >= 1, got {num_threads!r}")
        net, meta = load_net(path)
        torch.set_num_threads(num_threads)
        return cls(net, meta, Path(path) if path is not None else DEFAULT_WEIGHTS,
                   num_threads=num_threads)

    def predict(self, images: np.ndarray, h_min, speed) -> np.ndarray:
        """Batch risks in [0, 1] for (N, H, W, 3) uint8 frames and (N,) contexts."""
        with torch.inference_mode():
            risk = self.net(preprocess_images(images), context_features(h_min, speed))
        return risk.numpy().astype(np.float64)

    def estimate(self, query: RiskQuery) -> RiskResult:
        t0 = time.perf_counter()
        img = query.image
        if img is None:
            return RiskResult.invalid("embedded model needs query.image (an RGB frame)")
        if not isinstance(img, np.ndarray) or img.dtype != np.uint8 or img.ndim != 3 \
                or img.shape[2] not in (3, 4) or min(img.shape[:2]) < 8:
            shape = getattr(img, "shape", None)
            dtype = getattr(img, "dtype", type(img).__name__)
            return RiskResult.invalid(
                f"query.image must be an (H, W, 3) uint8 RGB array, got shape {shape} {dtype}")
        try:
            h_min, speed = float(query.h_min), float(query.speed)
        except (TypeError, ValueError):
            return RiskResult.invalid(f"query.h_min and query.speed must be numbers, got "
                                      f"{query.h_min!r}, {query.speed!r}")
        if torch.get_num_threads() != self.num_threads:
            torch.set_num_threads(self.num_threads)
        with torch.inference_mode():
            x = preprocess_images(img)
            ctx = context_features(h_min, speed)
            t1 = time.perf_counter()
            risk = float(self.net(x, ctx)[0])
        t2 = time.perf_counter()
        latency = {"preprocess": 1e3 * (t1 - t0), "forward": 1e3 * (t2 - t1),
                   "total": 1e3 * (t2 - t0)}
        if not math.isfinite(risk):
            return RiskResult.invalid("non_finite", latency_ms=latency)
        return RiskResult.ok(risk, raw=f'{{"risk": {risk:.4f}}}', latency_ms=latency)

    def describe(self) -> dict:
        return {"name": self.name, "needs_image": True, "weights": str(self.path),
                "arch": f"{ARCH} v{ARCH_VERSION}", "input": f"{INPUT_W}x{INPUT_H} RGB + (h_min, v)",
                "num_threads": self.num_threads}
