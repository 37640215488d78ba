"""Fuzzing the risk service with hypothesis: 2100 generated requests on loopback.

Random bytes, truncated and corrupted PNGs, PNG headers with huge dimensions, multipart forms
with missing or wrong fields, OpenAI chat bodies with wrong types and missing fields, bad JSON,
odd headers, methods, paths and Content-Encodings. The server runs a fast stand-in model (mean
brightness), so the fuzzing exercises the service, not a network. Every reply must be JSON with
status 200 (a valid request) or 4xx/5xx (with an ``error`` object), and ``/health`` must answer
afterwards.

The examples are fixed by the ``deterministic`` hypothesis profile (tests/conftest.py); under
``HYPOTHESIS_PROFILE=fuzz`` each batch draws 10x as many new random requests.
"""

import base64
import collections
import gzip
import http.client
import io
import json
import select
import socket
import struct
import urllib.parse
import zlib

import numpy as np
import pytest
from fixtures_vlm import multipart_body
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from alphaadj_drake.models.base import RiskModel, RiskResult
from alphaadj_drake.models.server import ServerThread, make_app

QUOTAS = {"bytes": 400, "png": 300, "dims": 250, "multipart": 250, "chat": 400, "json": 250,
          "odd": 250}
MAX_BODY = 256 * 1024
MAX_PIXELS = 1024 * 1024
REPLIES = collections.Counter()   # status -> count, over the module


class MeanBrightness(RiskModel):
    """A fast stand-in: risk = mean pixel value / 255."""

    name = "mean-brightness"

    def estimate(self, query):
        return RiskResult.ok(float(np.mean(query.image)) / 255.0, raw="mean")


@pytest.fixture(scope="module")
def server():
    s = ServerThread(make_app(MeanBrightness(), max_body_bytes=MAX_BODY,
                              max_image_pixels=MAX_PIXELS)).start()
    yield s
    s.stop()


def send(server, method, path, body=None, headers=None):
    """(status, content type, body bytes) over a fresh connection."""
    conn = http.client.HTTPConnection(server.host, server.port, timeout=30)
    try:
        conn.request(method, path, body=body, headers=headers or {})
        resp = conn.getresponse()
        return resp.status, resp.getheader("Content-Type", ""), resp.read()
    finally:
        conn.close()


def check_reply(status, ctype, data):
    """The invariant: JSON, and 200 or an error status with an error object."""
    REPLIES[status] += 1
    assert ctype.startswith("application/json"), (status, ctype, data[:200])
    body = json.loads(data)
    assert status == 200 or 400 <= status < 600, status
    if status == 200:
        assert isinstance(body, dict)
    else:
        assert isinstance(body["error"]["message"], str) and body["error"]["message"]


def health_still_answers(server):
    status, ctype, data = send(server, "GET", "/health")
    assert status == 200 and json.loads(data)["status"] == "ok"
    assert server._thread.is_alive()


def png(width=16, height=12, seed=0) -> bytes:
    from PIL import Image

    rng = np.random.default_rng(seed)
    buf = io.BytesIO()
    Image.fromarray(rng.integers(0, 256, (height, width, 3), dtype=np.uint8)).save(buf, "PNG")
    return buf.getvalue()


def png_header(width: int, height: int, tail: bytes = b"") -> bytes:
    """A PNG signature and an IHDR chunk claiming width x height, then ``tail``."""
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    chunk = struct.pack(">I", len(ihdr)) + b"IHDR" + ihdr
    chunk += struct.pack(">I", zlib.crc32(b"IHDR" + ihdr) & 0xFFFFFFFF)
    return b"\x89PNG\r\n\x1a\n" + chunk + tail


# derandomize, database and deadline come from the loaded profile (tests/conftest.py).
FUZZ = dict(suppress_health_check=list(HealthCheck))
CONTEXT = "Context: h_min=0.500 and current speed v=0.40 m/s."
CTYPES = ["image/png", "application/octet-stream", "application/json", "text/plain",
          "multipart/form-data", "multipart/form-data; boundary=", "image/png; charset=utf-8",
          "IMAGE/PNG", "", "application/x-www-form-urlencoded", "image/jpeg"]
header_text = st.text(st.characters(min_codepoint=32, max_codepoint=126), max_size=200)
contexts = st.one_of(st.none(), st.just(CONTEXT), header_text)


def risk_headers(ctype, context):
    headers = {"Content-Type": ctype} if ctype else {}
    if context is not None:
        headers["X-Risk-Context"] = context
    return headers


def quota(name):
    """QUOTAS[name], scaled by the profile's max_examples against the deterministic 100."""
    return QUOTAS[name] * max(1, settings.default.max_examples // 100)


def run_batch(name, server, strategy, one):
    """Send quota(name) generated requests through ``one``; then /health must answer."""
    count = [0]

    @settings(max_examples=quota(name), **FUZZ)
    @given(strategy)
    def fuzz(case):
        count[0] += 1
        check_reply(*one(case))

    fuzz()
    health_still_answers(server)
    assert count[0] == quota(name)
    print(f"fuzz[{name}]: {count[0]} requests; replies so far {dict(sorted(REPLIES.items()))}")


def test_quotas_reach_2000_requests():
    assert sum(QUOTAS.values()) >= 2000


def test_random_bytes(server):
    cases = st.tuples(st.binary(max_size=3000), st.sampled_from(CTYPES), contexts)
    run_batch("bytes", server, cases, lambda c: send(
        server, "POST", "/risk", c[0], risk_headers(c[1], c[2])))


def test_truncated_and_corrupted_pngs(server):
    def mangle(case):
        seed, cut, flips = case
        data = bytearray(png(seed=seed))
        for pos, value in flips:
            data[pos % len(data)] = value
        data = bytes(data[: max(1, int(cut * len(data)))])
        return send(server, "POST", "/risk", data, risk_headers("image/png", CONTEXT))

    cases = st.tuples(st.integers(0, 50), st.floats(0.0, 1.0),
                      st.lists(st.tuples(st.integers(0, 10**6), st.integers(0, 255)), max_size=4))
    run_batch("png", server, cases, mangle)


def test_huge_and_odd_dimensions(server):
    def claim(case):
        w, h, tail = case
        return send(server, "POST", "/risk", png_header(w, h, tail),
                    risk_headers("image/png", CONTEXT))

    dims = st.one_of(st.integers(0, 64), st.integers(1000, 5000), st.integers(2**16, 2**31 - 1))
    run_batch("dims", server, st.tuples(dims, dims, st.binary(max_size=64)), claim)


def test_multipart_with_missing_and_wrong_fields(server):
    payloads = st.one_of(st.binary(max_size=300), st.just(png()), st.just(b""),
                         st.just(CONTEXT.encode()), st.just("é \u2603".encode()))
    field = st.tuples(st.sampled_from(["image", "context", "img", "ctx", ""]),
                      st.sampled_from([None, "frame.png", "a\"b"]), payloads,
                      st.sampled_from([None, "image/png", "text/plain"]))

    def post(fields):
        body, headers = multipart_body(fields)
        return send(server, "POST", "/risk", body, headers)

    run_batch("multipart", server, st.lists(field, max_size=4), post)


def data_url(raw: bytes, b64=True, scheme="data:image/png;base64,"):
    return scheme + (base64.b64encode(raw).decode() if b64 else raw.decode("latin-1"))


json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-10**6, 10**6) | st.floats(allow_nan=False)
    | st.text(max_size=20),
    lambda children: st.lists(children, max_size=3) | st.dictionaries(st.text(max_size=8),
                                                                    children, max_size=3),
    max_leaves=8)
image_urls = st.one_of(
    st.just(data_url(png())), st.binary(max_size=200).map(data_url),
    st.just("http://example.invalid/x.png"), st.just("data:image/png,notbase64"),
    st.just("data:image/png;base64,@@@@"), json_values)
parts = st.one_of(
    st.fixed_dictionaries({"type": st.just("image_url"),
                           "image_url": st.one_of(st.fixed_dictionaries({"url": image_urls}),
                                                  image_urls)}),
    st.fixed_dictionaries({"type": st.just("text"), "text": st.one_of(st.just(CONTEXT),
                                                                      json_values)}),
    json_values)
messages = st.one_of(
    st.lists(st.fixed_dictionaries({"role": st.sampled_from(["user", "system", "assistant", 3]),
                                    "content": st.one_of(st.lists(parts, max_size=3),
                                                         json_values)}), max_size=3),
    json_values)
chat_bodies = st.fixed_dictionaries(
    {}, optional={"model": json_values, "messages": messages, "stream": json_values,
                  "max_tokens": json_values, "temperature": json_values})


def test_chat_bodies_with_wrong_types_and_missing_fields(server):
    run_batch("chat", server, chat_bodies, lambda body: send(
        server, "POST", "/v1/chat/completions", json.dumps(body).encode(),
        {"Content-Type": "application/json"}))


def test_bad_json_for_chat(server):
    good = json.dumps({"messages": [{"role": "user", "content": [
        {"type": "image_url", "image_url": {"url": data_url(png())}},
        {"type": "text", "text": CONTEXT}]}]})
    texts = st.one_of(
        st.binary(max_size=500),
        st.integers(1, len(good) - 1).map(lambda n: good[:n].encode()),   # truncated
        st.integers(1, 5000).map(lambda n: ("[" * n + "]" * n).encode()),  # deep nesting
        st.integers(1, 5000).map(lambda n: ('{"a":' * n + "1" + "}" * n).encode()),
        st.text(max_size=200).map(lambda t: t.encode("utf-8", "surrogatepass")),
        st.sampled_from([b"NaN", b"{\"messages\": NaN}", b"\xff\xfe{}", b"", b"null"]))
    run_batch("json", server, st.tuples(texts, st.sampled_from(
        ["application/json", "application/json; charset=latin-1", "text/json"])),
        lambda c: send(server, "POST", "/v1/chat/completions", c[0], {"Content-Type": c[1]}))


def test_odd_headers_methods_and_paths(server):
    names = st.text(st.sampled_from("abcdefghijklmnopqrstuvwxyz-XY0123"), min_size=1,
                    max_size=20).filter(lambda n: n.lower() not in (
                        "content-length", "transfer-encoding", "host", "connection",
                        "expect", "upgrade"))
    headers = st.dictionaries(names, header_text, max_size=4)
    encodings = st.sampled_from(["gzip", "deflate", "br", "zstd", "identity", "bogus",
                                 "gzip, deflate", "x-gzip", ""])
    known = st.one_of(st.sampled_from([
        {"Accept": "text/html"}, {"X-Risk-Context": "x" * 9000},
        {"Content-Type": "multipart/form-data; boundary=zz"},
        {"Content-Type": "image/png", "X-Risk-Context": ""}, {}]),
        st.builds(lambda e, t: {"Content-Encoding": e, "Content-Type": t}, encodings,
                  st.sampled_from(["image/png", "application/json", "multipart/form-data"])))
    paths = st.one_of(st.sampled_from(["/risk", "/health", "/v1/chat/completions",
                                       "/v1/models", "/", "/risk/", "/RISK", "/v1"]),
                      st.text(max_size=30).map(lambda t: "/" + urllib.parse.quote(t)))
    methods = st.sampled_from(["GET", "POST", "PUT", "DELETE", "PATCH", "OPTIONS"])
    streams = [zlib.compress(png()), gzip.compress(png()), zlib.compress(b"{}")]
    bodies = st.one_of(st.none(), st.binary(max_size=200), st.just(png()),
                       st.tuples(st.sampled_from(streams), st.floats(0.0, 1.0)).map(
                           lambda c: c[0][: int(c[1] * len(c[0]))]))  # cut-short streams
    cases = st.tuples(methods, paths, bodies, headers, known)

    def one(c):
        method, path, body, extra, special = c
        return send(server, method, path, body, {**extra, **special})

    run_batch("odd", server, cases, one)


def raw_exchange(server, data: bytes) -> bytes:
    with socket.create_connection((server.host, server.port), timeout=10) as sock:
        sock.sendall(data)
        return sock.recv(4096)


@pytest.mark.parametrize("request_bytes", [
    b"GARBAGE\r\n\r\n",
    b"\x00\x01\x02\xff\r\n\r\n",
    b"POST /risk HTTP/1.1\r\nHost: x\r\nContent-Length: abc\r\n\r\n",
    b"POST /risk HTTP/1.1\r\nHost: x\r\nX-Risk-Context: " + b"x" * 40000 + b"\r\n\r\n",
])
def test_malformed_http_is_rejected_before_the_app_and_the_server_stays_up(server, request_bytes):
    # aiohttp's HTTP parser answers these itself, with a text/plain 400: they never reach
    # the application, so they cannot get its JSON error body (a documented exception).
    reply = raw_exchange(server, request_bytes)
    assert reply.startswith(b"HTTP/1.") and b" 400 " in reply.split(b"\r\n", 1)[0]
    health_still_answers(server)


def _png_as_text_field():
    return multipart_body([("image", None, png(), None), ("context", None, CONTEXT.encode(), None)])


@pytest.mark.parametrize("path,body,headers", [
    pytest.param("/v1/chat/completions", b"not gzip",
                 {"Content-Encoding": "gzip", "Content-Type": "application/json"},
                 id="undecodable-gzip-body"),
    pytest.param("/v1/chat/completions", b"[" * 5000 + b"]" * 5000,
                 {"Content-Type": "application/json"}, id="deeply-nested-json"),
    pytest.param("/risk", b"--x\r\n", {"Content-Type": "multipart/form-data"},
                 id="multipart-without-boundary"),
    pytest.param("/risk", b"no boundary here", {"Content-Type": "multipart/form-data; boundary=b"},
                 id="multipart-garbage-body"),
    pytest.param("/risk", *_png_as_text_field(), id="multipart-png-without-filename"),
    pytest.param("/risk", *multipart_body([("image", "f.png", png(), "image/png"),
                                           ("context", None, b"\xff\xfe ctx", None)]),
                 id="multipart-context-not-utf8"),
    pytest.param("/risk", *multipart_body([("image", "f.png", png(), "image/png"),
                                           ("context", None, b"ctx", "text/plain; charset=nope")]),
                 id="multipart-unknown-charset"),
    pytest.param("/risk", b"not gzip", {"Content-Encoding": "gzip", "Content-Type": "image/png",
                                        "X-Risk-Context": CONTEXT}, id="undecodable-gzip-png"),
])
def test_client_mistakes_are_4xx_not_5xx(server, path, body, headers):
    status, ctype, data = send(server, "POST", path, body, headers)
    check_reply(status, ctype, data)
    error = json.loads(data)["error"]
    assert 400 <= status < 500 and error["type"] == "invalid_request_error", error
    assert error["param"], error  # names the field to fix
    health_still_answers(server)


def test_fuzzing_never_got_a_server_error(server):
    # The stand-in model never fails, so any 5xx over the module is a server bug.
    if sum(REPLIES.values()) < 2000:
        pytest.skip("needs the module's fuzz tests to run first (>= 2000 requests)")
    assert not {s for s in REPLIES if s >= 500}, dict(REPLIES)


def test_decoded_png_is_a_writable_array():
    from alphaadj_drake.models.server import decode_png

    image = decode_png(png(width=5, height=4))
    assert image.shape == (4, 5, 3) and image.dtype == np.uint8
    assert image.flags.writeable


# ---- Content-Encoding: every body gets the app's JSON answer, in bounded time ------------
# aiohttp's parser used to inflate bodies itself. A deflate stream that does not end got its
# text/plain 400 "deflate" on every path; when the body came in a later packet than the
# headers, the handler waited for a body that never ended: no answer at all (the flaky fuzz
# failure, and 30 s client timeouts while hypothesis shrank it: the 338 s run).
def exchange(server, head: bytes, body: bytes, split: bool, timeout_s: float = 10.0):
    """(status, content type, JSON body) of one raw request; with ``split`` the body goes in
    a second packet, after the server has read the headers. A hang fails as a timeout."""
    with socket.create_connection((server.host, server.port), timeout=timeout_s) as sock:
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        if split:
            sock.sendall(head)
            wait_for_reply(sock)  # the server reads the headers first (and may answer)
            sock.sendall(body)
        else:
            sock.sendall(head + body)
        reply = b""
        while b"\r\n\r\n" not in reply or len(reply) < reply.index(b"\r\n\r\n") + 4 + \
                _content_length(reply):
            chunk = sock.recv(65536)
            if not chunk:
                break
            reply += chunk
    head_text, _, data = reply.partition(b"\r\n\r\n")
    lines = head_text.decode("latin-1").split("\r\n")
    headers = dict(line.split(": ", 1) for line in lines[1:] if ": " in line)
    return int(lines[0].split()[1]), headers.get("Content-Type", ""), data


def wait_for_reply(sock, wait_s: float = 0.02) -> None:
    """Wait until the server answers or ``wait_s`` passes."""
    select.select([sock], [], [], wait_s)


def _content_length(reply: bytes) -> int:
    for line in reply.split(b"\r\n\r\n", 1)[0].split(b"\r\n"):
        if line.lower().startswith(b"content-length:"):
            return int(line.split(b":", 1)[1])
    return 0


def request_head(method, path, body, headers):
    lines = [f"{method} {path} HTTP/1.1", "Host: fuzz", f"Content-Length: {len(body)}"]
    lines += [f"{k}: {v}" for k, v in headers.items()]
    return ("\r\n".join(lines) + "\r\n\r\n").encode()


CUT_ZLIB = zlib.compress(png())[:40]           # a zlib stream that does not end
CUT_RAW_DEFLATE = zlib.compress(png())[2:40]   # a raw deflate stream that does not end
ENCODED_CASES = [  # (Content-Encoding, body, status on /risk)
    ("deflate", b"x", 400), ("deflate", CUT_ZLIB, 400), ("deflate", CUT_RAW_DEFLATE, 400),
    ("deflate", b"not deflate at all", 400), ("gzip", b"not gzip", 400),
    ("gzip", gzip.compress(png())[:30], 400), ("gzip", gzip.compress(png()) + b"tail", 400),
    ("br", b"x", 415), ("zstd", b"x", 415), ("bogus", png(), 415), ("gzip, deflate", b"x", 415),
]


@pytest.mark.parametrize("split", [False, True], ids=["one-packet", "body-later"])
@pytest.mark.parametrize("coding,body,status", ENCODED_CASES,
                         ids=[f"{c}-{i}" for i, (c, _, _) in enumerate(ENCODED_CASES)])
@pytest.mark.parametrize("path,ctype", [("/risk", "image/png"),
                                        ("/v1/chat/completions", "application/json")])
def test_undecodable_bodies_get_a_json_error_on_the_post_routes(server, path, ctype, coding,
                                                                body, status, split):
    headers = {"Content-Type": ctype, "Content-Encoding": coding, "X-Risk-Context": CONTEXT}
    got, reply_type, data = exchange(server, request_head("POST", path, body, headers), body,
                                     split)
    check_reply(got, reply_type, data)
    error = json.loads(data)["error"]
    assert got == status and error["param"] == "Content-Encoding", (got, error)


@pytest.mark.parametrize("split", [False, True], ids=["one-packet", "body-later"])
@pytest.mark.parametrize("method,path,status", [
    ("GET", "/health", 200), ("GET", "/v1/models", 200), ("GET", "/risk", 405),
    ("POST", "/health", 405), ("PUT", "/nowhere", 404)])
def test_routes_that_ignore_the_body_answer_json_whatever_its_encoding(server, method, path,
                                                                       status, split):
    for coding, body, _ in ENCODED_CASES:
        headers = {"Content-Type": "image/png", "Content-Encoding": coding}
        got, reply_type, data = exchange(server, request_head(method, path, body, headers),
                                         body, split)
        check_reply(got, reply_type, data)
        assert got == status, (coding, got, data[:200])


@pytest.mark.parametrize("coding,encode", [
    ("gzip", gzip.compress), ("x-gzip", gzip.compress), ("deflate", zlib.compress),
    ("deflate", lambda b: zlib.compress(b)[2:-4]),  # raw deflate, as some clients send it
    ("identity", lambda b: b)])
def test_compressed_bodies_that_decode_are_served(server, coding, encode):
    headers = {"Content-Type": "image/png", "X-Risk-Context": CONTEXT, "Content-Encoding": coding}
    status, ctype, data = send(server, "POST", "/risk", encode(png()), headers)
    assert status == 200 and json.loads(data)["valid"], data[:300]
    chat = json.dumps({"messages": [{"role": "user", "content": [
        {"type": "image_url", "image_url": {"url": data_url(png())}},
        {"type": "text", "text": CONTEXT}]}]}).encode()
    status, ctype, data = send(server, "POST", "/v1/chat/completions", encode(chat),
                               {"Content-Type": "application/json", "Content-Encoding": coding})
    assert status == 200 and json.loads(data)["alphaadj"]["valid"], data[:300]


def test_a_body_that_inflates_past_the_limit_is_413(server):
    bomb = gzip.compress(b"\0" * (4 * MAX_BODY))  # about 1 KiB on the wire
    assert len(bomb) < MAX_BODY
    status, ctype, data = send(server, "POST", "/risk", bomb, {
        "Content-Type": "image/png", "X-Risk-Context": CONTEXT, "Content-Encoding": "gzip"})
    check_reply(status, ctype, data)
    assert status == 413 and json.loads(data)["error"]["param"] == "Content-Encoding"


@pytest.mark.parametrize("part_coding", ["br", "gzip", "deflate", "bogus"])
def test_multipart_parts_with_a_bad_encoding_get_a_json_4xx(server, part_coding):
    body, headers = multipart_body([("image", "f.png", b"not compressed", "image/png"),
                                    ("context", None, CONTEXT.encode(), None)])
    body = body.replace(b"Content-Type: image/png\r\n",
                        f"Content-Type: image/png\r\nContent-Encoding: {part_coding}\r\n".encode())
    status, ctype, data = send(server, "POST", "/risk", body, headers)
    check_reply(status, ctype, data)
    assert 400 <= status < 500, data[:300]


def test_a_compressed_multipart_body_is_415_naming_the_fix(server):
    body, headers = multipart_body([("image", "f.png", png(), "image/png"),
                                    ("context", None, CONTEXT.encode(), None)])
    status, ctype, data = send(server, "POST", "/risk", gzip.compress(body),
                               {**headers, "Content-Encoding": "gzip"})
    check_reply(status, ctype, data)
    error = json.loads(data)["error"]
    assert status == 415 and "uncompressed" in error["message"], error


def test_a_body_that_stops_arriving_gets_a_json_408():
    with_short_wait = ServerThread(make_app(MeanBrightness(), body_timeout_s=0.3)).start()
    try:
        for path, ctype in (("/risk", "image/png"), ("/v1/chat/completions", "application/json")):
            head = (f"POST {path} HTTP/1.1\r\nHost: x\r\nContent-Type: {ctype}\r\n"
                    f"X-Risk-Context: {CONTEXT}\r\nContent-Length: 1000\r\n\r\n").encode()
            status, reply_type, data = exchange(with_short_wait, head, b"only part", False)
            check_reply(status, reply_type, data)
            assert status == 408 and json.loads(data)["error"]["code"] == "body_timeout"
        health_still_answers(with_short_wait)
    finally:
        with_short_wait.stop()
