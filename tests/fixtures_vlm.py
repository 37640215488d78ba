"""Shared helpers for the VLM service tests: the tiny LLaVA (built once per process in a
temporary folder), frames, stand-in models and a loopback server."""

from __future__ import annotations

import os

os.environ["HF_HUB_OFFLINE"] = "1"
os.environ.setdefault("OMP_NUM_THREADS", "1")

import atexit  # noqa: E402
import contextlib  # noqa: E402
import functools  # noqa: E402
import io  # noqa: E402
import shutil  # noqa: E402
import tempfile  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from alphaadj_drake.models.base import RiskModel, RiskQuery, RiskResult  # noqa: E402


@functools.cache
def tiny_folder() -> Path:
    """The tiny LLaVA, built once per test process into a temporary folder."""
    import torch

    from alphaadj_drake.models.tiny_llava import ensure_tiny_llava

    torch.set_num_threads(1)
    root = Path(tempfile.mkdtemp(prefix="alphaadj-test-"))
    atexit.register(shutil.rmtree, root, True)
    return ensure_tiny_llava(root / "tiny-llava")


@functools.cache
def tiny_model(mode: str = "score"):
    """A shared tiny LlavaRiskModel (do not patch it; load a fresh one for that)."""
    from alphaadj_drake.models.llava import LlavaRiskModel

    return LlavaRiskModel.from_folder(tiny_folder(), mode=mode, name="tiny-llava")


def frame(seed: int = 0, h: int = 240, w: int = 320) -> np.ndarray:
    """A deterministic (h, w, 3) uint8 frame: a gradient plus a seeded blob."""
    rng = np.random.default_rng(seed)
    img = np.zeros((h, w, 3), np.uint8)
    img[..., 0] = np.linspace(0, 255, w, dtype=np.uint8)[None, :]
    img[..., 1] = np.linspace(0, 255, h, dtype=np.uint8)[:, None]
    side = max(1, min(h, w) // 6)
    y, x = rng.integers(0, h - side + 1), rng.integers(0, w - side + 1)
    img[y:y + side, x:x + side] = rng.integers(0, 256, 3, dtype=np.uint8)
    return img


def query(image=None, context: str = "Context: h_min=0.500 and current speed v=0.40 m/s.",
          seed: int = 0) -> RiskQuery:
    return RiskQuery(image=frame(seed) if image is None else image, h_min=0.5, speed=0.4,
                     t_capture=0.0, context=context)


def png_bytes(image: np.ndarray) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(image).save(buf, format="PNG")
    return buf.getvalue()


class EchoModel(RiskModel):
    """Returns risk 0.5 with the context it received as ``raw`` (checks the plumbing)."""

    name = "echo"

    def __init__(self, delay_s: float = 0.0):
        self.delay_s = delay_s
        self.calls = 0
        self.active = 0
        self.max_active = 0
        self.last_query = None
        self._lock = threading.Lock()

    def estimate(self, query: RiskQuery) -> RiskResult:
        with self._lock:
            self.calls += 1
            self.active += 1
            self.max_active = max(self.max_active, self.active)
            self.last_query = query
        try:
            if self.delay_s:
                time.sleep(self.delay_s)
            h, w = query.image.shape[:2]
            return RiskResult.ok(0.5, query.context, {"preprocess": 0.0, "model": float(h * w)})
        finally:
            with self._lock:
                self.active -= 1


class RaisingModel(RiskModel):
    """A broken backend: ``estimate`` raises."""

    name = "raising"

    def estimate(self, query: RiskQuery) -> RiskResult:
        raise RuntimeError("simulated CUDA out of memory")


class ExceptionResultModel(RiskModel):
    """A backend that caught its own exception and reports it as a result."""

    name = "exception-result"

    def estimate(self, query: RiskQuery) -> RiskResult:
        return RiskResult.invalid("exception: RuntimeError: simulated failure")


@contextlib.contextmanager
def serve(model: RiskModel, **app_options):
    """Serve ``model`` on 127.0.0.1 at a free port; yields the base URL."""
    from alphaadj_drake.models.server import ServerThread, make_app

    server = ServerThread(make_app(model, **app_options)).start()
    try:
        yield server.url
    finally:
        server.stop()


@contextlib.contextmanager
def serve_app(app):
    """Serve any aiohttp app on 127.0.0.1 at a free port; yields the base URL."""
    from alphaadj_drake.models.server import ServerThread

    server = ServerThread(app).start()
    try:
        yield server.url
    finally:
        server.stop()


def multipart_body(fields, boundary: str = "fuzzboundary7e3") -> tuple[bytes, dict]:
    """(body, headers) of a multipart/form-data request; fields are (name, filename or None,
    bytes, content type or None)."""
    out = io.BytesIO()
    for name, filename, data, ctype in fields:
        disp = f'form-data; name="{name}"' + (f'; filename="{filename}"' if filename else "")
        out.write(f"--{boundary}\r\nContent-Disposition: {disp}\r\n".encode())
        if ctype:
            out.write(f"Content-Type: {ctype}\r\n".encode())
        out.write(b"\r\n" + data + b"\r\n")
    out.write(f"--{boundary}--\r\n".encode())
    return out.getvalue(), {"Content-Type": f"multipart/form-data; boundary={boundary}"}
