"""The risk service: an aiohttp application around any :class:`RiskModel`.

Endpoints
- ``POST /risk``: a PNG body (``Content-Type: image/png``) with the context in the header
  ``X-Risk-Context`` or the query parameter ``context``; or ``multipart/form-data`` with the
  fields ``image`` (PNG) and ``context``. Optional ``h_min``/``speed`` (headers
  ``X-Risk-H-Min``/``X-Risk-Speed``, query or form fields; else read from the context's
  ``h_min=... v=...``) fill the query for backends that use them (embedded). Answers
  ``{"risk": float|null, "valid": bool, "raw": str, "error": str|null, "latency_ms": {...}}``.
- ``GET /health``: the model's description (name, mode, device, quantisation) and counters.
- ``POST /v1/chat/completions`` (+ ``GET /v1/models``): the OpenAI chat shape; the image is
  a base64 ``data:image/png`` URL, the user text is the controller context (a leading copy of
  the base instruction is dropped, since the server prepends its own). The reply's content is
  JSON, ``{"risk": r}`` (``{"risk": null, "error": ...}`` without an estimate).

Names shared with the client are in :mod:`alphaadj_drake.models.protocol`. With an API key,
every path but ``/health`` needs ``Authorization: Bearer KEY`` (else a JSON 401).

Inference runs in a single-worker executor: requests queue and are never dropped. Every bad
request gets a JSON error ``{"error": {"message", "type", "code", "param"}}`` (the OpenAI
shape) with its 4xx status; a model exception gives a 500 JSON error and the server stays up.
Bodies are decoded here, not in aiohttp's parser (``auto_decompress=False``): a gzip/deflate
body that does not inflate, is cut short or inflates past the body limit gets a JSON 400/413,
any other Content-Encoding a JSON 415, and a body that stops arriving a JSON 408.
"""

from __future__ import annotations

import asyncio
import base64
import binascii
import concurrent.futures
import dataclasses as dc
import hmac
import io
import json
import logging
import math
import re
import signal
import threading
import time
import uuid
import warnings
import zlib
from typing import Optional

import numpy as np
from aiohttp import web

from alphaadj_drake.models import protocol as P
from alphaadj_drake.models.base import RiskModel, RiskQuery, RiskResult
from alphaadj_drake.models.prompt import BASE_INSTRUCTION

log = logging.getLogger(__name__)

MIB = 1024 * 1024
DEFAULT_MAX_BODY_BYTES = 8 * MIB
DEFAULT_MAX_IMAGE_PIXELS = 4096 * 4096
DEFAULT_MAX_CONTEXT_CHARS = 8192
DEFAULT_BODY_TIMEOUT_S = 10.0
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
CONTEXT_HEADER = P.CONTEXT_HEADER
NUMBER_FIELDS = P.NUMBER_HEADERS  # field -> header
CODINGS = ("gzip", "x-gzip", "deflate")  # request Content-Encodings decoded here
_CONTEXT_NUMBERS = {"h_min": re.compile(r"h_min\s*=\s*([-+]?[\d.]+(?:[eE][-+]?\d+)?)"),
                    "speed": re.compile(r"\bv\s*=\s*([-+]?[\d.]+(?:[eE][-+]?\d+)?)")}
RAW_IMAGE_TYPES = P.RAW_IMAGE_TYPES

_STATUS_CODES = {400: "bad_request", 404: "not_found", 405: "method_not_allowed",
                 413: "too_large", 415: "unsupported_media_type"}


class RequestError(Exception):
    """A bad request: HTTP status, a machine-readable code, a message and the field."""

    def __init__(self, status: int, code: str, message: str, param: Optional[str] = None,
                 headers: Optional[dict] = None):
        super().__init__(message)
        self.status, self.code, self.message, self.param = status, code, message, param
        self.headers = headers


def json_error(status: int, code: str, message: str, param: Optional[str] = None,
               headers: Optional[dict] = None, **extra) -> web.Response:
    kind = "invalid_request_error" if status < 500 else "server_error"
    body = {"error": {"message": message, "type": kind, "code": code, "param": param, **extra}}
    return web.json_response(body, status=status, headers=headers)


def content_coding(header: Optional[str]) -> Optional[str]:
    """The body's content coding (gzip, x-gzip, deflate), None for none or identity;
    a 415 RequestError for any other or for more than one."""
    codings = [c.strip().lower() for c in (header or "").split(",")]
    codings = [c for c in codings if c and c != "identity"]
    if not codings:
        return None
    if len(codings) > 1 or codings[0] not in CODINGS:
        raise RequestError(415, "unsupported_encoding",
                           f"Content-Encoding {header!r} is not accepted: send the body "
                           f"uncompressed, or compressed once with one of {', '.join(CODINGS)}",
                           "Content-Encoding")
    return codings[0]


def decode_content(data: bytes, coding: Optional[str], max_bytes: int) -> bytes:
    """The body inflated from ``coding`` (see :func:`content_coding`), at most ``max_bytes``;
    a 400 RequestError if it does not inflate, is cut short or has bytes after its end, a 413
    if it inflates past ``max_bytes``."""
    if coding is None or not data:
        return data
    if coding == "deflate":  # RFC 9110: zlib-wrapped; some clients send raw deflate
        zlib_header = len(data) >= 2 and data[0] & 0x0F == 8 and (data[0] << 8 | data[1]) % 31 == 0
        wbits = zlib.MAX_WBITS if zlib_header else -zlib.MAX_WBITS
    else:
        wbits = 16 + zlib.MAX_WBITS
    fix = f"send it uncompressed, or a complete {coding} stream of the body"
    inflater = zlib.decompressobj(wbits)
    try:
        out = inflater.decompress(data, max_bytes + 1)
    except zlib.error as e:
        raise RequestError(400, "bad_encoding", f"the body does not decode as {coding} ({e}): "
                           f"{fix}", "Content-Encoding") from e
    if len(out) > max_bytes or inflater.unconsumed_tail:
        raise RequestError(413, "body_too_large", f"the {coding} body inflates to over "
                           f"{max_bytes} bytes, the limit", "Content-Encoding")
    if not inflater.eof:
        raise RequestError(400, "bad_encoding", f"the {coding} body is cut short (its stream "
                           f"does not end): {fix}", "Content-Encoding")
    if inflater.unused_data:
        raise RequestError(400, "bad_encoding", f"the body has {len(inflater.unused_data)} "
                           f"bytes after its {coding} stream ends: {fix}", "Content-Encoding")
    return out


def decode_png(data: bytes, *, max_pixels: int = DEFAULT_MAX_IMAGE_PIXELS,
               param: str = "image") -> np.ndarray:
    """PNG bytes -> (H, W, 3) uint8 RGB; RequestError for anything else or anything huge."""
    from PIL import Image

    if not data:
        raise RequestError(400, "missing_field", f"'{param}' is empty: send PNG bytes", param)
    if not data.startswith(PNG_SIGNATURE):
        raise RequestError(415, "not_png", f"'{param}' is not a PNG (bad signature)", param)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)
            img = Image.open(io.BytesIO(data), formats=["PNG"])
            width, height = img.size
            if width * height > max_pixels:
                raise RequestError(
                    413, "image_too_large",
                    f"'{param}' is {width}x{height} px, over the limit of {max_pixels} px", param)
            img.load()
            return np.array(img.convert("RGB"), dtype=np.uint8)  # writable, owned
    except RequestError:
        raise
    except Image.DecompressionBombError as e:
        raise RequestError(413, "image_too_large", f"'{param}': {e}", param) from e
    except Exception as e:
        raise RequestError(400, "bad_image", f"'{param}' does not decode as PNG: {e}", param) from e


def _check_context(context, max_chars: int, param: str = "context") -> str:
    if context is None:
        raise RequestError(400, "missing_field",
                           f"'{param}' is missing: send it in the {CONTEXT_HEADER} header, the "
                           "'context' query parameter or a multipart field", param)
    if not isinstance(context, str):
        raise RequestError(400, "bad_field", f"'{param}' must be text", param)
    if len(context) > max_chars:
        raise RequestError(400, "context_too_long",
                           f"'{param}' has {len(context)} characters, over {max_chars}", param)
    return context


def _query_numbers(given: dict, context: str) -> dict:
    """h_min and speed for the query: as sent, else read from the controller context (the
    embedded backend needs them; the VLM reads the context), else NaN."""
    out = {}
    for field, pattern in _CONTEXT_NUMBERS.items():
        text = given.get(field)
        if text is None:
            found = pattern.search(context)
            text = found.group(1) if found else "nan"
            param = "context"
        else:
            param = field
        try:
            out[field] = float(text)
        except (TypeError, ValueError):
            if param == "context":
                out[field] = math.nan
            else:
                raise RequestError(400, "bad_field", f"'{field}' must be a number, got "
                                   f"{str(text)[:40]!r}", field) from None
    return out


@dc.dataclass
class ServiceState:
    model: RiskModel
    executor: concurrent.futures.ThreadPoolExecutor
    max_body_bytes: int
    max_image_pixels: int
    max_context_chars: int
    model_name: str
    body_timeout_s: float = DEFAULT_BODY_TIMEOUT_S
    auth: bool = False
    served: int = 0
    failed: int = 0
    pending: int = 0


STATE = web.AppKey("risk_service_state", ServiceState)


def _ms(a: float, b: float) -> float:
    return round((b - a) * 1e3, 3)


async def _estimate(state: ServiceState, image: np.ndarray, context: str,
                    numbers: dict) -> RiskResult:
    """Run the model in the single-worker executor; exceptions become 500 RequestErrors."""
    query = RiskQuery(image=image, h_min=numbers["h_min"], speed=numbers["speed"],
                      t_capture=0.0, context=context)
    t_submit = time.perf_counter()

    def call():
        t_start = time.perf_counter()
        return t_start, state.model.estimate(query)

    state.pending += 1
    try:
        t_start, result = await asyncio.get_running_loop().run_in_executor(state.executor, call)
    except Exception as e:
        state.failed += 1
        log.exception("risk model raised")
        raise RequestError(500, "model_error", f"the model raised {type(e).__name__}: {e}") from e
    finally:
        state.pending -= 1
    if not isinstance(result, RiskResult):
        state.failed += 1
        raise RequestError(500, "model_error", f"the model returned {type(result).__name__}")
    if not result.valid and (result.error or "").startswith("exception"):
        state.failed += 1
        raise RequestError(500, "model_error", f"the model failed: {result.error}")
    state.served += 1
    latency = {k: v for k, v in result.latency_ms.items() if k != "total"}  # total: ours
    latency["queue"] = _ms(t_submit, t_start)
    return dc.replace(result, latency_ms=latency)


async def _decode(image_bytes: bytes, state: ServiceState, param: str = "image") -> np.ndarray:
    # Off the event loop: a large PNG takes a while to inflate.
    return await asyncio.get_running_loop().run_in_executor(
        None, lambda: decode_png(image_bytes, max_pixels=state.max_image_pixels, param=param))


def _check_length(request: web.Request, state: ServiceState) -> None:
    if request.content_length is not None and request.content_length > state.max_body_bytes:
        raise RequestError(413, "body_too_large",
                           f"body is {request.content_length} bytes, over the limit of "
                           f"{state.max_body_bytes} bytes: send a smaller (or more compressed) "
                           "image, or start the server with a larger --max-body-mb", "body")


def _payload_error(e: Exception) -> RequestError:
    return RequestError(400, "bad_body", f"the body does not arrive whole ({e}): send exactly "
                        "Content-Length bytes, or valid chunked framing", "body")


def _body_timeout(state: ServiceState) -> RequestError:
    return RequestError(408, "body_timeout", f"the body did not arrive within "
                        f"{state.body_timeout_s:g} s: send the whole body at once, and exactly "
                        "Content-Length bytes of it", "body")


async def _read_body(request: web.Request, state: ServiceState) -> bytes:
    """The decoded body bytes, read within the body timeout (see :func:`decode_content`)."""
    coding = content_coding(request.headers.get("Content-Encoding"))
    try:
        data = await asyncio.wait_for(request.read(), state.body_timeout_s)
    except asyncio.TimeoutError as e:
        raise _body_timeout(state) from e
    except web.RequestPayloadError as e:
        raise _payload_error(e) from e
    if coding is None:
        return data
    # Off the event loop: inflating up to the body limit takes a while.
    return await asyncio.get_running_loop().run_in_executor(
        None, decode_content, data, coding, state.max_body_bytes)


async def _read_form(request: web.Request, state: ServiceState):
    """The multipart form; 400s naming the fix for a bad boundary, body or text part."""
    if content_coding(request.headers.get("Content-Encoding")) is not None:
        raise RequestError(415, "unsupported_encoding", "a multipart body must come "
                           "uncompressed: drop the Content-Encoding (PNG parts are compressed "
                           "already), or send the PNG as the raw body", "Content-Encoding")
    try:
        return await asyncio.wait_for(request.post(), state.body_timeout_s)
    except asyncio.TimeoutError as e:
        raise _body_timeout(state) from e
    except web.RequestPayloadError as e:
        raise _payload_error(e) from e
    except (UnicodeDecodeError, LookupError) as e:  # a text part (no filename) in a bad charset
        if isinstance(e, UnicodeDecodeError) and bytes(e.object).startswith(PNG_SIGNATURE):
            raise RequestError(400, "bad_field", "multipart 'image' came as a text part (no "
                               "filename): send it as a file part, e.g. filename=\"frame.png\" "
                               "and Content-Type: image/png", "image") from e
        raise RequestError(400, "bad_field", f"a multipart text part (one without a filename) "
                           f"is not valid text ({e}): send 'context' as UTF-8 text and 'image' "
                           "as a file part with a filename", "context") from e
    except ValueError as e:  # missing/unknown boundary, unnamed or nested parts
        raise RequestError(400, "bad_multipart", f"the multipart body does not parse ({e}): send "
                           "Content-Type: multipart/form-data; boundary=B and parts delimited by "
                           "--B, each with a Content-Disposition name", "Content-Type") from e


def _form_text(value):
    if isinstance(value, web.FileField):
        return value.file.read().decode("utf-8", "replace")
    if isinstance(value, (bytes, bytearray)):
        return bytes(value).decode("utf-8", "replace")
    return value


async def _read_risk_request(request: web.Request, state: ServiceState):
    """(png bytes, context, {h_min, speed} as sent) from a raw PNG body or a multipart form."""
    ctype = request.content_type
    if ctype == "multipart/form-data":
        form = await _read_form(request, state)
        image = form.get(P.IMAGE_FIELD)
        if image is None:
            raise RequestError(400, "missing_field", "multipart field 'image' is missing", "image")
        if isinstance(image, str):
            raise RequestError(415, "not_png", "multipart 'image' must be a file part holding "
                               "PNG bytes, not text", "image")
        data = image.file.read() if isinstance(image, web.FileField) else bytes(image)
        numbers = {f: _form_text(form[f]) for f in NUMBER_FIELDS if f in form}
        return data, _form_text(form.get(P.CONTEXT_FIELD)), numbers
    if ctype in RAW_IMAGE_TYPES:
        data = await _read_body(request, state)
        context = request.headers.get(CONTEXT_HEADER, request.query.get(P.CONTEXT_FIELD))
        numbers = {}
        for field, header in NUMBER_FIELDS.items():
            value = request.headers.get(header, request.query.get(field))
            if value is not None:
                numbers[field] = value
        return data, context, numbers
    raise RequestError(415, "unsupported_media_type",
                       f"Content-Type {ctype!r} is not accepted: send image/png with the "
                       f"{CONTEXT_HEADER} header, or multipart/form-data with 'image' and "
                       "'context'", "Content-Type")


async def handle_risk(request: web.Request) -> web.Response:
    t0 = time.perf_counter()
    state = request.app[STATE]
    _check_length(request, state)
    data, context, given = await _read_risk_request(request, state)
    context = _check_context(context, state.max_context_chars)
    numbers = _query_numbers(given, context)
    t1 = time.perf_counter()
    image = await _decode(data, state)
    t2 = time.perf_counter()
    result = await _estimate(state, image, context, numbers)
    latency = {**result.latency_ms, "read": _ms(t0, t1), "decode": _ms(t1, t2),
               "server_total": _ms(t0, time.perf_counter())}
    return web.json_response({"risk": result.risk, "valid": result.valid, "raw": result.raw,
                              "error": result.error, "latency_ms": latency})


async def handle_health(request: web.Request) -> web.Response:
    state = request.app[STATE]
    try:
        info = dict(state.model.describe())
    except Exception as e:
        info = {"name": state.model_name, "describe_error": f"{type(e).__name__}: {e}"}
    body = {"status": "ok", "model": state.model_name, "mode": info.get("mode"),
            "device": info.get("device"), "quant": info.get("quant"), "details": info,
            "auth": "bearer" if state.auth else "none", "served": state.served,
            "failed": state.failed, "pending": state.pending}
    return web.json_response(body)


async def handle_models(request: web.Request) -> web.Response:
    state = request.app[STATE]
    return web.json_response({"object": "list", "data": [
        {"id": state.model_name, "object": "model", "created": 0, "owned_by": "alphaadj"}]})


def _chat_inputs(body) -> tuple[bytes, str]:
    """(png bytes, context) from an OpenAI chat-completions request body."""
    if not isinstance(body, dict):
        raise RequestError(400, "bad_request", "the body must be a JSON object", "body")
    if body.get("stream"):
        raise RequestError(400, "unsupported", "stream=true is not supported", "stream")
    messages = body.get("messages")
    if not isinstance(messages, list) or not messages:
        raise RequestError(400, "missing_field", "'messages' must be a non-empty list", "messages")
    users = [m for m in messages if isinstance(m, dict) and m.get("role") == "user"]
    if not users:
        raise RequestError(400, "missing_field", "no message with role 'user'", "messages")
    content = users[-1].get("content")
    parts = [{"type": "text", "text": content}] if isinstance(content, str) else content
    if not isinstance(parts, list):
        raise RequestError(400, "bad_field", "message content must be text or a list of parts",
                           "messages.content")
    texts, urls = [], []
    for part in parts:
        if not isinstance(part, dict):
            raise RequestError(400, "bad_field", "content parts must be objects", "messages.content")
        if part.get("type") == "text":
            texts.append(str(part.get("text", "")))
        elif part.get("type") == "image_url":
            ref = part.get("image_url")
            urls.append(ref.get("url") if isinstance(ref, dict) else ref)
    if not urls:
        raise RequestError(400, "missing_field",
                           "no image: add a content part {'type': 'image_url', 'image_url': "
                           "{'url': 'data:image/png;base64,...'}}", "image_url")
    url = urls[-1]
    if not isinstance(url, str) or not url.startswith("data:"):
        raise RequestError(400, "bad_field", "image_url must be a base64 data URL "
                           "(remote URLs are not fetched)", "image_url")
    header, _, payload = url.partition(",")
    if not header.endswith(";base64"):
        raise RequestError(400, "bad_field", "image_url must be base64-encoded", "image_url")
    try:
        data = base64.b64decode(payload, validate=True)
    except (binascii.Error, ValueError) as e:
        raise RequestError(400, "bad_image", f"image_url is not valid base64: {e}",
                           "image_url") from e
    context = " ".join(t.strip() for t in texts if t.strip())
    if context.startswith(BASE_INSTRUCTION):
        context = context[len(BASE_INSTRUCTION):].strip()
    return data, context


async def handle_chat(request: web.Request) -> web.Response:
    t0 = time.perf_counter()
    state = request.app[STATE]
    _check_length(request, state)
    if request.content_type != "application/json":
        raise RequestError(415, "unsupported_media_type",
                           f"Content-Type {request.content_type!r}: send application/json",
                           "Content-Type")
    raw_body = await _read_body(request, state)
    try:
        body = json.loads(raw_body)
    except (ValueError, UnicodeDecodeError) as e:
        raise RequestError(400, "invalid_json", f"the body is not valid JSON: {e}",
                           "body") from e
    except RecursionError as e:
        raise RequestError(400, "invalid_json", "the JSON body is nested too deeply: send the "
                           "chat-completions shape ({'messages': [...]})", "body") from e
    data, context = _chat_inputs(body)
    context = _check_context(context, state.max_context_chars, "messages.content")
    t1 = time.perf_counter()
    image = await _decode(data, state, "image_url")
    t2 = time.perf_counter()
    result = await _estimate(state, image, context, _query_numbers({}, context))
    latency = {**result.latency_ms, "read": _ms(t0, t1), "decode": _ms(t1, t2),
               "server_total": _ms(t0, time.perf_counter())}
    # JSON content either way, so any OpenAI client gets a parseable answer.
    content = json.dumps({"risk": round(result.risk, 6)} if result.valid
                         else {"risk": None, "error": result.error})
    return web.json_response({
        "id": f"chatcmpl-{uuid.uuid4().hex}",
        "object": "chat.completion",
        "created": int(time.time()),
        "model": state.model_name,
        "choices": [{"index": 0, "finish_reason": "stop",
                     "message": {"role": "assistant", "content": content}}],
        P.EXTENSION_KEY: {"risk": result.risk, "valid": result.valid, "raw": result.raw,
                     "error": result.error, "latency_ms": latency},
    })


@web.middleware
async def json_errors(request: web.Request, handler):
    """Every failure as a JSON error; the server never goes down on a request."""
    try:
        return await handler(request)
    except RequestError as e:
        return json_error(e.status, e.code, e.message, e.param, e.headers)
    except web.HTTPException as e:
        if e.status < 400:
            raise
        return json_error(e.status, _STATUS_CODES.get(e.status, f"http_{e.status}"),
                          e.text or e.reason)
    except asyncio.CancelledError:
        raise
    except Exception as e:
        log.exception("unhandled error in %s", request.path)
        return json_error(500, "internal_error", f"{type(e).__name__}: {e}")


def require_api_key(api_key: str):
    """A middleware: every path but /health needs ``Authorization: Bearer api_key``."""
    expected = api_key.encode()

    @web.middleware
    async def check_key(request: web.Request, handler):
        if request.path not in P.OPEN_PATHS:
            scheme, _, token = request.headers.get(P.AUTH_HEADER, "").strip().partition(" ")
            given = token.strip().encode("utf-8", "replace")
            # compare_digest first, so that a wrong scheme costs the same time.
            if not (hmac.compare_digest(given, expected)
                    and scheme.lower() == P.AUTH_SCHEME.lower()):
                raise RequestError(401, "invalid_api_key",
                                   f"missing or wrong API key: send the header '{P.AUTH_HEADER}: "
                                   f"{P.AUTH_SCHEME} KEY' (the key the server was started "
                                   f"with; clients read it from {P.API_KEY_ENV})",
                                   P.AUTH_HEADER, {"WWW-Authenticate": P.AUTH_SCHEME})
        return await handler(request)

    return check_key


def make_app(model: RiskModel, *, max_body_bytes: int = DEFAULT_MAX_BODY_BYTES,
             max_image_pixels: int = DEFAULT_MAX_IMAGE_PIXELS,
             max_context_chars: int = DEFAULT_MAX_CONTEXT_CHARS,
             body_timeout_s: float = DEFAULT_BODY_TIMEOUT_S, api_key: Optional[str] = None,
             model_name: Optional[str] = None, close_model: bool = False) -> web.Application:
    """The aiohttp application serving ``model`` (see the module doc); with ``api_key``, every
    path but /health needs ``Authorization: Bearer api_key``."""
    if not isinstance(model, RiskModel):
        raise TypeError(f"model must be a RiskModel, got {type(model).__name__}")
    for field, value in (("max_body_bytes", max_body_bytes), ("max_image_pixels", max_image_pixels),
                         ("max_context_chars", max_context_chars)):
        if not isinstance(value, int) or value < 1:
            raise ValueError(f"{field} must be a positive int, got {value!r}")
    if isinstance(body_timeout_s, bool) or not isinstance(body_timeout_s, (int, float)) \
            or not math.isfinite(body_timeout_s) or body_timeout_s <= 0:
        raise ValueError(f"body_timeout_s must be a positive number of seconds, "
                         f"got {body_timeout_s!r}")
    middlewares = [json_errors]
    if api_key is not None:
        middlewares.append(require_api_key(P.check_api_key(api_key, "api_key")))
    # Headers may carry the context: let the HTTP parser take it, so that our own length
    # check answers with a JSON error. Bodies are decoded by the handlers (decode_content):
    # aiohttp's parser answers a deflate stream that does not end with its own text/plain
    # 400, or, when the body comes in a later packet than the headers, never answers.
    line = max(8190, 4 * max_context_chars + 1024)
    app = web.Application(client_max_size=max_body_bytes, middlewares=middlewares,
                          handler_args={"max_field_size": line, "max_line_size": line,
                                        "auto_decompress": False})
    executor = concurrent.futures.ThreadPoolExecutor(max_workers=1, thread_name_prefix="risk-model")
    app[STATE] = ServiceState(model, executor, max_body_bytes, max_image_pixels,
                              max_context_chars, model_name or getattr(model, "name", "risk-model"),
                              float(body_timeout_s), api_key is not None)

    async def on_cleanup(app: web.Application) -> None:
        executor.shutdown(wait=False, cancel_futures=True)
        if close_model:
            model.close()

    app.on_cleanup.append(on_cleanup)
    app.router.add_post(P.RISK_PATH, handle_risk)
    app.router.add_get(P.HEALTH_PATH, handle_health)
    app.router.add_get(P.MODELS_PATH, handle_models)
    app.router.add_post(P.CHAT_PATH, handle_chat)
    return app


class ServerThread:
    """Serve an app on ``host:port`` (0 = a free port) from a background thread.

    For tests, benchmarks and embedding; ``url`` is set once it listens.
    """

    def __init__(self, app: web.Application, host: str = "127.0.0.1", port: int = 0):
        self.app, self.host, self.port = app, host, port
        self.url: Optional[str] = None
        self._loop = asyncio.new_event_loop()
        self._ready = threading.Event()
        self._error: Optional[BaseException] = None
        self._runner: Optional[web.AppRunner] = None
        self._thread = threading.Thread(target=self._main, name="risk-server", daemon=True)

    def _main(self) -> None:
        asyncio.set_event_loop(self._loop)
        try:
            self._loop.run_until_complete(self._start())
        except BaseException as e:  # reported to start()
            self._error = e
            self._ready.set()
            return
        self._ready.set()
        self._loop.run_forever()
        self._loop.run_until_complete(self._loop.shutdown_default_executor())
        self._loop.close()

    async def _start(self) -> None:
        self._runner = web.AppRunner(self.app, access_log=None, shutdown_timeout=2.0)
        await self._runner.setup()
        site = web.TCPSite(self._runner, self.host, self.port)
        await site.start()
        self.port = self._runner.addresses[0][1]
        self.url = f"http://{self.host}:{self.port}"

    def start(self, timeout_s: float = 10.0) -> ServerThread:
        self._thread.start()
        if not self._ready.wait(timeout_s):
            raise TimeoutError("risk server did not start")
        if self._error is not None:
            raise self._error
        return self

    def stop(self, timeout_s: float = 10.0) -> None:
        """Close the listener and open connections, then end the thread."""
        if not self._thread.is_alive():
            return
        if self._runner is not None:
            done = asyncio.run_coroutine_threadsafe(self._runner.cleanup(), self._loop)
            try:
                done.result(timeout=timeout_s)
            except Exception as e:
                log.warning("risk server cleanup: %s: %s", type(e).__name__, e)
        self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join(timeout=timeout_s)

    def __enter__(self) -> ServerThread:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


async def serve_forever(app: web.Application, host: str, port: int) -> None:
    runner = web.AppRunner(app, shutdown_timeout=5.0)
    await runner.setup()
    try:
        site = web.TCPSite(runner, host, port)
        await site.start()
        bound = runner.addresses[0][1]
        info = app[STATE].model.describe()
        auth = "bearer" if app[STATE].auth else "none"
        print(f"alphaadj risk service on http://{host}:{bound}  model={app[STATE].model_name} "
              f"mode={info.get('mode')} device={info.get('device')} quant={info.get('quant')} "
              f"auth={auth}", flush=True)
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                loop.add_signal_handler(sig, stop.set)
            except (NotImplementedError, RuntimeError):
                pass
        await stop.wait()
    finally:
        await runner.cleanup()
