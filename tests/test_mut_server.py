"""The server's request validation: for each path, one input that this path alone rejects
(the validators called directly, then the same paths over HTTP on loopback)."""

import asyncio
import base64
import gzip
import io
import json
import math
import socket
import urllib.parse
import zlib

import numpy as np
import pytest
from aiohttp import web
from fixtures_vlm import EchoModel, multipart_body, serve, serve_app
from PIL import Image

from alphaadj_drake.models import protocol as P
from alphaadj_drake.models import server as S


def rejects(fn, *args, **kw):
    with pytest.raises(S.RequestError) as info:
        fn(*args, **kw)
    e = info.value
    return e.status, e.code, e.param


@pytest.mark.parametrize("header, coding", [(None, None), ("", None), ("identity", None),
                                            (" GZip ", "gzip"), ("x-gzip", "x-gzip"),
                                            ("deflate, identity", "deflate")])
def test_content_coding_accepts_one_known_coding(header, coding):
    assert S.content_coding(header) == coding


@pytest.mark.parametrize("header", ["br", "gzip, gzip", "gzip, deflate"])
def test_content_coding_refuses_others_and_stacks(header):
    assert rejects(S.content_coding, header) == (415, "unsupported_encoding", "Content-Encoding")
    with pytest.raises(S.RequestError) as info:
        S.content_coding(header)
    assert info.value.message == (f"Content-Encoding {header!r} is not accepted: send the body "
                                  "uncompressed, or compressed once with one of gzip, x-gzip, "
                                  "deflate")


BODY = b'{"context": "h_min=1.0"}' * 4


@pytest.mark.parametrize("coding, data", [
    ("gzip", gzip.compress(BODY)),
    ("deflate", zlib.compress(BODY)),  # zlib-wrapped, as RFC 9110 says
    ("deflate", zlib.compress(BODY)[2:-4]),  # raw deflate, as some clients send
    (None, BODY),
])
def test_decode_content_inflates(coding, data):
    assert S.decode_content(data, coding, 1000) == BODY
    assert S.decode_content(b"", coding, 1000) == b""


def message_of(fn, *args, **kw):
    with pytest.raises(S.RequestError) as info:
        fn(*args, **kw)
    return info.value.param, info.value.message


def test_decode_content_messages_name_the_coding_and_the_fix():
    packed = gzip.compress(BODY)
    fix = "send it uncompressed, or a complete gzip stream of the body"
    assert message_of(S.decode_content, packed[:-8], "gzip", 1000) == (
        "Content-Encoding", f"the gzip body is cut short (its stream does not end): {fix}")
    assert message_of(S.decode_content, packed + b"xx", "gzip", 1000) == (
        "Content-Encoding", f"the body has 2 bytes after its gzip stream ends: {fix}")
    param, message = message_of(S.decode_content, b"not gzip", "gzip", 1000)
    assert param == "Content-Encoding" and message.startswith("the body does not decode as gzip (")
    assert message.endswith(f"): {fix}")
    assert message_of(S.decode_content, packed, "gzip", 10) == (
        "Content-Encoding", "the gzip body inflates to over 10 bytes, the limit")


def test_decode_content_tells_zlib_from_raw_deflate_by_the_two_byte_header():
    body = bytes(range(23))  # a final stored block of 23 bytes: its first bytes 01 17 ...
    raw = b"\x01" + len(body).to_bytes(2, "little") + (0xFFFF ^ len(body)).to_bytes(2, "little")
    assert (raw[0] << 8 | raw[1]) % 31 == 0 and raw[0] & 0x0F != 8  # FCHECK ok, CM not 8
    assert S.decode_content(raw + body, "deflate", 100) == body
    stored = b"hello"  # a non-final stored block whose padding bit makes the CM nibble 8
    raw = bytes([0x08]) + len(stored).to_bytes(2, "little") + \
        (0xFFFF ^ len(stored)).to_bytes(2, "little") + stored + b"\x01\x00\x00\xff\xff"
    assert (raw[0] << 8 | raw[1]) % 31 != 0
    assert S.decode_content(raw, "deflate", 100) == stored
    # Two bytes are a whole zlib header: 0x88 asks for a 2^16 window, which zlib refuses.
    assert "does not decode as deflate" in message_of(S.decode_content, b"\x88\x1c", "deflate",
                                                      100)[1]
    assert "cut short" in message_of(S.decode_content, b"\x88", "deflate", 100)[1]  # raw


def test_a_body_that_inflates_past_the_limit_is_refused_without_inflating_it_all():
    import tracemalloc

    bomb = gzip.compress(b"\0" * 20_000_000, 1)  # about 90 kB on the wire
    tracemalloc.start()
    try:
        assert rejects(S.decode_content, bomb, "gzip", 1000)[:2] == (413, "body_too_large")
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 1_000_000, peak  # the limit and change, not 20 MB


def test_gzip_means_gzip_not_zlib():
    assert rejects(S.decode_content, zlib.compress(BODY), "gzip", 1000)[:2] == (400,
                                                                              "bad_encoding")


def test_decode_content_rejection_paths():
    packed = gzip.compress(BODY)
    assert rejects(S.decode_content, b"not gzip at all", "gzip", 1000)[:2] == (400, "bad_encoding")
    assert rejects(S.decode_content, packed[:-8], "gzip", 1000)[:2] == (400, "bad_encoding")
    assert rejects(S.decode_content, packed + b"xx", "gzip", 1000)[:2] == (400, "bad_encoding")
    assert rejects(S.decode_content, packed, "gzip", len(BODY) - 1) == (413, "body_too_large",
                                                                       "Content-Encoding")
    assert S.decode_content(packed, "gzip", len(BODY)) == BODY  # exactly at the limit


def png(width=4, height=3):
    buf = io.BytesIO()
    Image.new("RGB", (width, height), (10, 20, 30)).save(buf, format="PNG")
    return buf.getvalue()


def test_decode_png_returns_an_owned_rgb_array():
    a = S.decode_png(png())
    assert a.shape == (3, 4, 3) and a.dtype == np.uint8 and a.flags.writeable
    assert tuple(a[0, 0]) == (10, 20, 30)
    assert S.decode_png(png(4, 3), max_pixels=12).shape == (3, 4, 3)  # exactly at the limit


def test_decode_png_rejection_paths():
    assert rejects(S.decode_png, b"") == (400, "missing_field", "image")
    assert rejects(S.decode_png, b"GIF89a....", param="frame") == (415, "not_png", "frame")
    assert rejects(S.decode_png, png(4, 3), max_pixels=11) == (413, "image_too_large", "image")
    broken = S.PNG_SIGNATURE + b"\x00\x00\x00\rIHDR garbage"
    assert rejects(S.decode_png, broken) == (400, "bad_image", "image")


def test_check_context_messages():
    assert message_of(S._check_context, None, 10) == (
        "context", "'context' is missing: send it in the X-Risk-Context header, the 'context' "
                   "query parameter or a multipart field")
    assert message_of(S._check_context, b"x", 10, param="messages.content") == (
        "messages.content", "'messages.content' must be text")
    assert message_of(S._check_context, "abc", 2) == (
        "context", "'context' has 3 characters, over 2")


def test_decode_png_makes_every_png_mode_rgb():
    for mode in ("L", "RGBA", "P", "I;16"):
        buf = io.BytesIO()
        Image.new(mode, (3, 2)).save(buf, format="PNG")
        a = S.decode_png(buf.getvalue())
        assert a.shape == (2, 3, 3) and a.dtype == np.uint8, mode


def test_decode_png_past_pillows_own_bomb_limit(monkeypatch):
    # Pillow warns past MAX_IMAGE_PIXELS and refuses past twice that; with a max_pixels above
    # its limit, the warning is silenced and the refusal is our 413.
    monkeypatch.setattr(Image, "MAX_IMAGE_PIXELS", 20)
    assert S.decode_png(png(5, 5), max_pixels=100).shape == (5, 5, 3)  # 25 px: a warning
    e = rejects(S.decode_png, png(7, 7), max_pixels=100, param="frame")  # 49 px > 2 * 20
    assert e == (413, "image_too_large", "frame")
    param, message = message_of(S.decode_png, png(7, 7), max_pixels=100, param="frame")
    assert message.startswith("'frame': ") and "49 pixels" in message


def test_check_context_rejection_paths():
    assert S._check_context("ok", 2) == "ok"  # exactly at the limit
    assert rejects(S._check_context, None, 10) == (400, "missing_field", "context")
    assert rejects(S._check_context, 3, 10, param="prompt") == (400, "bad_field", "prompt")
    assert rejects(S._check_context, "abc", 2) == (400, "context_too_long", "context")


def test_query_numbers_that_do_not_parse_in_the_context_are_nan():
    got = S._query_numbers({}, "h_min=1.2.3 and v=...")  # the pattern matches, float() fails
    assert math.isnan(got["h_min"]) and math.isnan(got["speed"])
    got = S._query_numbers({"h_min": "0.5"}, "v=1..2")
    assert got["h_min"] == 0.5 and math.isnan(got["speed"])
    long = "9" * 30 + "x" * 30
    assert message_of(S._query_numbers, {"speed": long}, "") == (
        "speed", f"'speed' must be a number, got {long[:40]!r}")


def test_query_numbers_from_fields_from_the_context_or_nan():
    assert S._query_numbers({"h_min": "1.5", "speed": "-0.25"}, "") == {"h_min": 1.5,
                                                                        "speed": -0.25}
    got = S._query_numbers({}, "Context: h_min=2.5e-1 and current speed v=0.30 m/s.")
    assert got == {"h_min": 0.25, "speed": 0.3}
    got = S._query_numbers({"speed": "0.1"}, "h_min=unknown, v=9")
    assert math.isnan(got["h_min"]) and got["speed"] == 0.1  # a sent field wins
    assert rejects(S._query_numbers, {"h_min": "high"}, "") == (400, "bad_field", "h_min")
    assert rejects(S._query_numbers, {"speed": "1,5"}, "") == (400, "bad_field", "speed")


PNG_URL = "data:image/png;base64,iVBORw0KGgo="


def chat(content, role="user", **body):
    return dict({"messages": [{"role": "system", "content": "sys"},
                              {"role": role, "content": content}]}, **body)


def test_chat_inputs_reads_the_last_user_message_and_strips_the_base_instruction():
    parts = [{"type": "text", "text": f" {S.BASE_INSTRUCTION} "},
             {"type": "text", "text": "h_min=1.0"}, {"type": "text", "text": "  "},
             {"type": "text"}, {"type": "audio", "text": "not text"},
             {"type": "image_url", "image_url": {"url": "data:image/png;base64,AAAA"}},
             {"type": "image_url", "image_url": PNG_URL}]  # a bare URL string, the last wins
    data, context = S._chat_inputs(chat(parts))
    assert data == b"\x89PNG\r\n\x1a\n" and context == "h_min=1.0"
    body = chat([{"type": "image_url", "image_url": {"url": PNG_URL}}])
    body["messages"].insert(0, {"role": "user", "content": "older"})
    assert S._chat_inputs(body) == (b"\x89PNG\r\n\x1a\n", "")
    assert S._chat_inputs(dict(chat([{"type": "image_url", "image_url": {"url": PNG_URL}},
                                     {"type": "text", "text": "a"}]), stream=False))[1] == "a"


NO_IMAGE = ("no image: add a content part {'type': 'image_url', 'image_url': "
            "{'url': 'data:image/png;base64,...'}}")
REMOTE = "image_url must be a base64 data URL (remote URLs are not fetched)"


@pytest.mark.parametrize("body, code, param, message", [
    ([], "bad_request", "body", "the body must be a JSON object"),
    (chat("x", stream=True), "unsupported", "stream", "stream=true is not supported"),
    ({"messages": []}, "missing_field", "messages", "'messages' must be a non-empty list"),
    ({"messages": {"role": "user"}}, "missing_field", "messages",
     "'messages' must be a non-empty list"),
    (chat("x", role="assistant"), "missing_field", "messages", "no message with role 'user'"),
    ({"messages": ["user"]}, "missing_field", "messages", "no message with role 'user'"),
    (chat({"type": "text"}), "bad_field", "messages.content",
     "message content must be text or a list of parts"),
    (chat(["text"]), "bad_field", "messages.content", "content parts must be objects"),
    (chat("just text"), "missing_field", "image_url", NO_IMAGE),
    (chat([{"type": "image_url", "image_url": {"url": "https://x/y.png"}}]), "bad_field",
     "image_url", REMOTE),
    (chat([{"type": "image_url", "image_url": {"url": "data:image/png,abc"}}]), "bad_field",
     "image_url", "image_url must be base64-encoded"),
    (chat([{"type": "image_url", "image_url": {"url": "data:image/png;x,y;base64,AAAA"}}]),
     "bad_field", "image_url", "image_url must be base64-encoded"),  # the first comma ends it
    (chat([{"type": "image_url", "image_url": {"url": "data:image/png;base64,@@"}}]),
     "bad_image", "image_url", "image_url is not valid base64: *"),
    (chat([{"type": "image_url", "image_url": {"url": "data:image/png;base64,AA,AA"}}]),
     "bad_image", "image_url", "image_url is not valid base64: *"),
    (chat([{"type": "image_url", "image_url": None}]), "bad_field", "image_url", REMOTE),
])
def test_chat_inputs_rejection_paths(body, code, param, message):
    with pytest.raises(S.RequestError) as info:
        S._chat_inputs(body)
    e = info.value
    assert (e.status, e.code, e.param) == (400, code, param)
    if message.endswith("*"):
        assert e.message.startswith(message[:-1]) and len(e.message) > len(message), e.message
    else:
        assert e.message == message


# ---- Over HTTP: for each validation path, one request that this path alone rejects --------
# A server with small limits and the EchoModel (risk 0.5, the context back as ``raw``). Each
# rejected request is otherwise valid, so only the path under test can refuse it; each error
# names the field (``param``, and in its message). The accept side sends the boundary values.
BODY_LIMIT = 3000
PIXEL_LIMIT = 48  # 8 x 6
CONTEXT_LIMIT = 40
KEY = "k3y-for-tests"
OK_CONTEXT = "h_min=0.5 v=0.4"
GOOD = png(8, 6)  # exactly PIXEL_LIMIT pixels
JSON = {"Content-Type": "application/json"}
FORM = {"Content-Type": "multipart/form-data; boundary=BND"}


@pytest.fixture(scope="module")
def limited():
    model = EchoModel()
    with serve(model, max_body_bytes=BODY_LIMIT, max_image_pixels=PIXEL_LIMIT,
               max_context_chars=CONTEXT_LIMIT) as url:
        yield url, model


def exchange(url, head: bytes, body: bytes = b""):
    """(status, headers, JSON body) of one request written byte for byte on a socket."""
    parts = urllib.parse.urlsplit(url)
    with socket.create_connection((parts.hostname, parts.port), timeout=10) as sock:
        sock.sendall(head + b"Connection: close\r\n\r\n" + body)
        reply = read_reply(sock)
    head_text, _, data = reply.partition(b"\r\n\r\n")
    lines = head_text.decode("latin-1").split("\r\n")
    headers = dict(line.split(": ", 1) for line in lines[1:] if ": " in line)
    return int(lines[0].split()[1]), headers, json.loads(data)


def read_reply(sock) -> bytes:
    """One reply: its head and Content-Length bytes of body (the server may keep the
    connection open after an error, with the request's body unread)."""
    reply = b""
    while b"\r\n\r\n" not in reply or len(reply) < reply.index(b"\r\n\r\n") + 4 + next(
            (int(line.split(b":", 1)[1]) for line in reply.split(b"\r\n\r\n", 1)[0].split(b"\r\n")
             if line.lower().startswith(b"content-length:")), 0):
        chunk = sock.recv(65536)
        if not chunk:
            break
        reply += chunk
    return reply


def post(url, path, body: bytes, headers: dict, query: str = ""):
    """(status, JSON body) of a POST with Content-Length."""
    lines = [f"POST {path}{query} HTTP/1.1", "Host: t", f"Content-Length: {len(body)}"]
    lines += [f"{k}: {v}" for k, v in headers.items()]
    status, _, reply = exchange(url, ("\r\n".join(lines) + "\r\n").encode("utf-8"), body)
    return status, reply


def refused(answer, status, code, param, *words, exact=None):
    """``answer`` is a JSON error with this status, code and param, whose message names
    ``param`` (or ``words``, when given) so that the client knows what to fix; with
    ``exact``, the message is that text."""
    got, reply = answer
    assert got == status, reply
    error = reply["error"]
    assert (error["code"], error["param"]) == (code, param), error
    assert error["type"] == "invalid_request_error"
    for word in words or (param,):
        assert word in error["message"], (word, error["message"])
    if exact is not None:
        assert error["message"] == exact
    return error["message"]


def raw_png(url, body=GOOD, context=OK_CONTEXT, query="", **headers):
    hdrs = {"Content-Type": "image/png", **({P.CONTEXT_HEADER: context} if context else {}),
            **headers}
    return post(url, "/risk", body, hdrs, query)


def form(*parts) -> bytes:
    """multipart/form-data with boundary BND: parts are (name, filename or None, bytes,
    content type or None)."""
    return multipart_body(parts, boundary="BND")[0]


IMAGE_PART = ("image", "f.png", GOOD, "image/png")
CONTEXT_PART = ("context", None, OK_CONTEXT.encode(), None)


def chat_body(context=OK_CONTEXT, image=GOOD, **extra) -> bytes:
    url = "data:image/png;base64," + base64.b64encode(image).decode()
    return json.dumps(dict({"messages": [{"role": "user", "content": [
        {"type": "image_url", "image_url": {"url": url}},
        {"type": "text", "text": context}]}]}, **extra)).encode()


def padded(data: bytes, size: int) -> bytes:
    """PNG bytes with zeros after IEND up to ``size`` bytes (the decoder ignores them)."""
    assert len(data) <= size
    return data + b"\0" * (size - len(data))


def context_of(n: int) -> str:
    text = "c" * (n - len(OK_CONTEXT) - 1) + " " + OK_CONTEXT
    assert len(text) == n
    return text


# -- /risk with a raw PNG body
def test_risk_accepts_the_boundary_values(limited):
    url, model = limited
    at_limit = context_of(CONTEXT_LIMIT)
    status, reply = raw_png(url, padded(GOOD, BODY_LIMIT), at_limit)
    assert status == 200 and reply["valid"] and reply["raw"] == at_limit, reply
    assert model.last_query.image.shape == (6, 8, 3)
    assert (model.last_query.h_min, model.last_query.speed) == (0.5, 0.4)
    status, reply = raw_png(url, gzip.compress(padded(GOOD, BODY_LIMIT)),
                            **{"Content-Encoding": "gzip"})  # inflates to exactly the limit
    assert status == 200 and reply["valid"], reply


def test_risk_reads_context_and_numbers_from_header_query_or_context(limited):
    url, model = limited
    query = "?" + urllib.parse.urlencode({"context": "q", "h_min": "2", "speed": "-1e-1"})
    status, reply = post(url, "/risk", GOOD, {"Content-Type": "application/octet-stream"}, query)
    assert status == 200 and reply["raw"] == "q", reply
    assert (model.last_query.h_min, model.last_query.speed) == (2.0, -0.1)
    status, reply = raw_png(url, context="h_min=1 v=2", query="?h_min=7&speed=8",
                            **{"X-Risk-H-Min": "3", "X-Risk-Speed": "4"})
    assert status == 200 and (model.last_query.h_min, model.last_query.speed) == (3.0, 4.0)
    status, reply = raw_png(url, context="h_min=1 v=2", query="?speed=8&context=other")
    assert status == 200 and reply["raw"] == "h_min=1 v=2", reply  # the header beats the query
    assert (model.last_query.h_min, model.last_query.speed) == (1.0, 8.0)


def test_risk_content_type_path(limited):
    refused(raw_png(limited[0], **{"Content-Type": "text/plain"}), 415,
            "unsupported_media_type", "Content-Type",
            exact="Content-Type 'text/plain' is not accepted: send image/png with the "
                  "X-Risk-Context header, or multipart/form-data with 'image' and 'context'")


def test_risk_content_length_path(limited):
    got, reply = raw_png(limited[0], padded(GOOD, BODY_LIMIT + 1))
    assert got == 413 and reply["error"]["code"] == "body_too_large", reply
    assert reply["error"]["param"] == "body"
    message = reply["error"]["message"]
    assert f"body is {BODY_LIMIT + 1} bytes" in message and f"{BODY_LIMIT} bytes" in message
    assert "--max-body-mb" in message


def test_a_chunked_body_past_the_limit_gets_aiohttps_413_as_json(limited):
    # No Content-Length: aiohttp's own client_max_size check answers, through json_errors.
    body = padded(GOOD, BODY_LIMIT + 10)
    chunked = f"{len(body):x}\r\n".encode() + body + b"\r\n0\r\n\r\n"
    head = (f"POST /risk HTTP/1.1\r\nHost: t\r\nContent-Type: image/png\r\n"
            f"{P.CONTEXT_HEADER}: c\r\nTransfer-Encoding: chunked\r\n").encode()
    status, headers, reply = exchange(limited[0], head, chunked)
    assert status == 413 and headers["Content-Type"].startswith("application/json")
    assert reply["error"]["code"] == "too_large", reply
    assert reply["error"]["type"] == "invalid_request_error"
    assert str(BODY_LIMIT) in reply["error"]["message"]


def test_risk_content_encoding_paths(limited):
    url = limited[0]
    refused(raw_png(url, **{"Content-Encoding": "br"}), 415, "unsupported_encoding",
            "Content-Encoding", "Content-Encoding 'br'", "gzip")
    refused(raw_png(url, **{"Content-Encoding": "gzip"}), 400, "bad_encoding",
            "Content-Encoding", "gzip")  # a PNG sent as it is, but labelled gzip
    refused(raw_png(url, gzip.compress(padded(GOOD, BODY_LIMIT + 1)),
                    **{"Content-Encoding": "gzip"}),
            413, "body_too_large", "Content-Encoding", f"over {BODY_LIMIT} bytes")


def test_risk_image_paths(limited):
    url = limited[0]
    refused(raw_png(url, b""), 400, "missing_field", "image", "'image' is empty")
    refused(raw_png(url, b"GIF89a" + GOOD), 415, "not_png", "image", "'image' is not a PNG")
    refused(raw_png(url, GOOD[:30]), 400, "bad_image", "image", "'image' does not decode")
    refused(raw_png(url, png(9, 6)), 413, "image_too_large", "image", "9x6",
            f"limit of {PIXEL_LIMIT} px")


def test_risk_context_paths(limited):
    url = limited[0]
    refused(raw_png(url, context=None), 400, "missing_field", "context",
            exact="'context' is missing: send it in the X-Risk-Context header, the 'context' "
                  "query parameter or a multipart field")
    refused(raw_png(url, context=context_of(CONTEXT_LIMIT + 1)), 400, "context_too_long",
            "context", f"{CONTEXT_LIMIT + 1} characters, over {CONTEXT_LIMIT}")


def test_risk_number_paths(limited):
    url = limited[0]
    refused(raw_png(url, **{"X-Risk-H-Min": "high"}), 400, "bad_field", "h_min",
            "'h_min' must be a number", "'high'")
    refused(raw_png(url, query="?speed=fast"), 400, "bad_field", "speed", "'speed'")


# -- /risk with a multipart form
def test_form_accepts_file_text_and_bytes_parts(limited):
    url, model = limited
    at_limit = context_of(CONTEXT_LIMIT)
    status, reply = post(url, "/risk", form(IMAGE_PART, ("context", "c.txt", at_limit.encode(),
                                                         "text/plain"),
                                            ("h_min", None, b"1.5", None),
                                            ("speed", "s.txt", b"-2", None)), FORM)
    assert status == 200 and reply["raw"] == at_limit, reply
    assert (model.last_query.h_min, model.last_query.speed) == (1.5, -2.0)
    # Parts without a filename and a non-text type come as bytes.
    status, reply = post(url, "/risk", form(("image", None, GOOD, "application/octet-stream"),
                                            ("context", None, b"h_min=0.25", "application/x")),
                         FORM)
    assert status == 200 and reply["raw"] == "h_min=0.25", reply
    assert model.last_query.h_min == 0.25 and model.last_query.image.shape == (6, 8, 3)
    # A file part that is not UTF-8: the bad byte becomes U+FFFD, not an error.
    status, reply = post(url, "/risk", form(IMAGE_PART, ("context", "c.txt", b"h_min=0.75 \xff",
                                                         "text/plain")), FORM)
    assert status == 200 and reply["raw"] == "h_min=0.75 \ufffd", reply
    assert model.last_query.h_min == 0.75


def test_form_paths(limited):
    url = limited[0]
    refused(post(url, "/risk", form(CONTEXT_PART), FORM), 400, "missing_field", "image",
            exact="multipart field 'image' is missing")
    refused(post(url, "/risk", form(("image", None, b"text, not a file", None), CONTEXT_PART),
                 FORM), 415, "not_png", "image",
            exact="multipart 'image' must be a file part holding PNG bytes, not text")
    refused(post(url, "/risk", form(("image", None, GOOD, None), CONTEXT_PART), FORM), 400,
            "bad_field", "image",
            exact="multipart 'image' came as a text part (no filename): send it as a file "
                  'part, e.g. filename="frame.png" and Content-Type: image/png')
    message = refused(post(url, "/risk", form(IMAGE_PART, ("context", None, b"\xff\xfe", None)),
                           FORM), 400, "bad_field", "context")
    assert message.startswith("a multipart text part (one without a filename) is not valid "
                              "text (")
    assert message.endswith("): send 'context' as UTF-8 text and 'image' as a file part with "
                            "a filename")
    refused(post(url, "/risk", form(IMAGE_PART, ("context", None, b"c", "text/plain; charset=x")),
                 FORM), 400, "bad_field", "context", "'context' as UTF-8")
    message = refused(post(url, "/risk", form(IMAGE_PART, CONTEXT_PART),
                           {"Content-Type": "multipart/form-data"}),
                      400, "bad_multipart", "Content-Type")
    assert message.startswith("the multipart body does not parse (")
    assert message.endswith("): send Content-Type: multipart/form-data; boundary=B and parts "
                            "delimited by --B, each with a Content-Disposition name")
    refused(post(url, "/risk", form(IMAGE_PART, CONTEXT_PART),
                 {**FORM, "Content-Encoding": "gzip"}), 415, "unsupported_encoding", "Content-Encoding",
            exact="a multipart body must come uncompressed: drop the Content-Encoding (PNG parts "
                  "are compressed already), or send the PNG as the raw body")
    refused(post(url, "/risk", form(IMAGE_PART), FORM), 400, "missing_field", "context")
    refused(post(url, "/risk", form(IMAGE_PART, ("context", None, b"x" * 41, None)), FORM), 400,
            "context_too_long", "context", f"over {CONTEXT_LIMIT}")
    refused(post(url, "/risk", form(IMAGE_PART, CONTEXT_PART, ("speed", None, b"1,5", None)),
                 FORM), 400, "bad_field", "speed", "'speed' must be a number")


def test_form_identity_encoding_is_accepted(limited):
    status, reply = post(limited[0], "/risk", form(IMAGE_PART, CONTEXT_PART),
                         {**FORM, "Content-Encoding": "identity"})
    assert status == 200 and reply["raw"] == OK_CONTEXT, reply


# -- /v1/chat/completions
def test_chat_accepts_the_boundary_values(limited):
    url, model = limited
    at_limit = context_of(CONTEXT_LIMIT)
    status, reply = post(url, P.CHAT_PATH, chat_body(at_limit), JSON)
    assert status == 200 and reply[P.EXTENSION_KEY]["raw"] == at_limit, reply
    assert (model.last_query.h_min, model.last_query.speed) == (0.5, 0.4)
    status, reply = post(url, P.CHAT_PATH, gzip.compress(chat_body()),
                         {**JSON, "Content-Encoding": "x-gzip"})
    assert status == 200 and reply[P.EXTENSION_KEY]["valid"], reply


def test_chat_paths(limited):
    url = limited[0]
    refused(post(url, P.CHAT_PATH, chat_body(), {"Content-Type": "text/plain"}), 415,
            "unsupported_media_type", "Content-Type", "'text/plain'", "application/json")
    refused(post(url, P.CHAT_PATH, chat_body()[:-1], JSON), 400, "invalid_json", "body",
            "not valid JSON")
    refused(post(url, P.CHAT_PATH, b'{"messages": "\xff"}', JSON), 400, "invalid_json", "body",
            "not valid JSON")
    refused(post(url, P.CHAT_PATH, b"[" * 1450 + b"]" * 1450, JSON), 400, "invalid_json", "body",
            "nested too deeply")  # valid JSON, but past the decoder's recursion limit
    refused(post(url, P.CHAT_PATH, chat_body(), {**JSON, "Content-Encoding": "br"}), 415,
            "unsupported_encoding", "Content-Encoding", "'br'")
    refused(post(url, P.CHAT_PATH, chat_body(context_of(CONTEXT_LIMIT + 1)), JSON), 400,
            "context_too_long", "messages.content", "'messages.content' has 41 characters")
    refused(post(url, P.CHAT_PATH, chat_body(image=png(9, 6)), JSON), 413, "image_too_large",
            "image_url", "'image_url' is 9x6 px")
    refused(post(url, P.CHAT_PATH, chat_body(image=b"GIF89a"), JSON), 415, "not_png",
            "image_url", "'image_url' is not a PNG")


# -- the API key
@pytest.fixture(scope="module")
def keyed():
    with serve(EchoModel(), api_key=KEY) as url:
        yield url


def get(url, path, auth: bytes = b""):
    head = f"GET {path} HTTP/1.1\r\nHost: t\r\n".encode()
    return exchange(url, head + (b"Authorization: " + auth + b"\r\n" if auth else b""))


def test_key_accepts_any_case_of_the_scheme_and_spaces_around_the_key(keyed):
    for auth in (f"Bearer {KEY}", f"bearer {KEY}", f"BEARER {KEY}", f"Bearer   {KEY}  "):
        status, _, reply = get(keyed, P.MODELS_PATH, auth.encode())
        assert status == 200 and reply["data"][0]["id"] == "echo", (auth, reply)
    status, _, reply = get(keyed, P.HEALTH_PATH)  # open without a key
    assert status == 200 and reply["auth"] == "bearer"
    status, reply = post(keyed, P.CHAT_PATH, chat_body(), {**JSON, "Authorization":
                                                            f"Bearer {KEY}"})
    assert status == 200 and reply[P.EXTENSION_KEY]["valid"], reply


@pytest.mark.parametrize("auth", [b"", f"Bearer {KEY}x".encode(), f"Basic {KEY}".encode(),
                                  KEY.encode(), b"Bearer caf\xc3\xa9", b"Bearer \xff\xfe"],
                         ids=["none", "wrong-key", "wrong-scheme", "no-scheme", "utf8", "bytes"])
def test_key_path(keyed, auth):
    status, headers, reply = get(keyed, P.MODELS_PATH, auth)
    refused((status, reply), 401, "invalid_api_key", "Authorization",
            "'Authorization: Bearer KEY'", P.API_KEY_ENV)
    assert headers["WWW-Authenticate"] == "Bearer"


def test_key_is_checked_before_the_body(keyed):
    refused(raw_png(keyed, b""), 401, "invalid_api_key", "Authorization")


# -- a body that stops arriving
def test_body_timeout_path():
    with serve(EchoModel(), body_timeout_s=0.2) as url:
        for path, ctype in (("/risk", "image/png"), (P.CHAT_PATH, "application/json"),
                            ("/risk", FORM["Content-Type"])):
            head = (f"POST {path} HTTP/1.1\r\nHost: t\r\nContent-Type: {ctype}\r\n"
                    f"{P.CONTEXT_HEADER}: c\r\nContent-Length: 1000\r\n").encode()
            status, _, reply = exchange(url, head, b"--BND\r\n")
            refused((status, reply), 408, "body_timeout", "body", "within 0.2 s",
                    "Content-Length")


# -- json_errors: aiohttp's own HTTP errors and unexpected exceptions as JSON
def test_json_errors_turns_every_failure_into_json():
    app = S.make_app(EchoModel())

    async def boom(request):
        raise RuntimeError("kaboom")

    async def conflict(request):
        raise web.HTTPConflict(text="")

    async def bad(request):
        raise web.HTTPBadRequest(text="bad thing")

    async def moved(request):
        raise web.HTTPFound("/health")

    for path, handler in (("/boom", boom), ("/conflict", conflict), ("/bad", bad),
                          ("/moved", moved)):
        app.router.add_get(path, handler)
    with serve_app(app) as url:
        status, _, reply = get(url, "/boom")
        assert status == 500 and reply["error"]["code"] == "internal_error"
        assert reply["error"]["type"] == "server_error"
        assert reply["error"]["message"] == "RuntimeError: kaboom"
        status, _, reply = get(url, "/conflict")
        assert (status, reply["error"]["code"], reply["error"]["message"]) == (409, "http_409",
                                                                              "Conflict")
        status, _, reply = get(url, "/bad")
        assert (status, reply["error"]["code"], reply["error"]["message"]) == (400, "bad_request",
                                                                              "bad thing")
        assert reply["error"]["type"] == "invalid_request_error"
        status, _, reply = get(url, "/nowhere")
        assert (status, reply["error"]["code"]) == (404, "not_found")
        status, reply = post(url, "/health", b"", {})
        assert (status, reply["error"]["code"]) == (405, "method_not_allowed")
        parts = urllib.parse.urlsplit(url)
        with socket.create_connection((parts.hostname, parts.port), timeout=10) as sock:
            sock.sendall(b"GET /moved HTTP/1.1\r\nHost: t\r\nConnection: close\r\n\r\n")
            reply = read_reply(sock)
        assert reply.startswith(b"HTTP/1.1 302 ") and b"\r\nLocation: /health\r\n" in reply


# -- the read paths that aiohttp's parser leaves to the handler, with a stand-in request
class FakeRequest:
    def __init__(self, raises=None, body=b"", headers=None):
        self.headers, self.raises, self.body = headers or {}, raises, body

    async def read(self):
        if self.raises is not None:
            raise self.raises
        return self.body

    post = read


def state(**kw):
    return S.ServiceState(EchoModel(), None, kw.pop("max_body_bytes", 100), 100, 100, "m",
                          **kw)


def read_fails(reader, request, **kw):
    with pytest.raises(S.RequestError) as info:
        asyncio.run(reader(request, state(**kw)))
    e = info.value
    return e.status, e.code, e.param, e.message


@pytest.mark.parametrize("reader", [S._read_body, S._read_form])
def test_read_payload_and_timeout_paths(reader):
    status, code, param, message = read_fails(reader, FakeRequest(web.RequestPayloadError("cut")))
    assert (status, code, param) == (400, "bad_body", "body") and "(cut)" in message
    assert "Content-Length" in message and "chunked" in message
    status, code, param, message = read_fails(reader, FakeRequest(asyncio.TimeoutError()),
                                              body_timeout_s=1.5)
    assert (status, code, param) == (408, "body_timeout", "body") and "within 1.5 s" in message


def test_read_body_inflates_to_the_state_limit_and_passes_identity_through():
    run = asyncio.run
    assert run(S._read_body(FakeRequest(body=b"abc"), state())) == b"abc"
    packed = gzip.compress(b"x" * 100)
    assert run(S._read_body(FakeRequest(body=packed, headers={"Content-Encoding": "gzip"}),
                            state())) == b"x" * 100
    assert read_fails(S._read_body, FakeRequest(body=packed, headers={"Content-Encoding": "gzip"}),
                      max_body_bytes=99)[:3] == (413, "body_too_large", "Content-Encoding")


def test_read_form_value_errors_name_the_fix():
    status, code, param, message = read_fails(S._read_form, FakeRequest(ValueError("no boundary")))
    assert (status, code, param) == (400, "bad_multipart", "Content-Type")
    assert "(no boundary)" in message and "boundary=B" in message
    status, code, param, message = read_fails(S._read_form, FakeRequest(LookupError("charset x")))
    assert (status, code, param) == (400, "bad_field", "context") and "(charset x)" in message


def test_form_text_decodes_file_and_byte_parts():
    field = web.FileField("context", "c.txt", io.BytesIO("h_min=1 \u00e9".encode()),
                          "text/plain", None)
    assert S._form_text(field) == "h_min=1 \u00e9"
    assert S._form_text(bytearray(b"a\xffb")) == "a\ufffdb"
    assert S._form_text(b"ab") == "ab" and S._form_text("t") == "t" and S._form_text(None) is None
