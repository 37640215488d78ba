"""The conservative risk parser: a table of model replies and what they must parse to."""

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from alphaadj_drake.models.parse import ParsedRisk, parse_risk

NO = None  # "no estimate": invalid, risk None

CASES = [
    # plain and wrapped JSON
    ('{"risk": 0.7}', 0.7),
    ('Sure! {"risk": 0.7}', 0.7),
    ('```json\n{"risk": 0.25}\n```', 0.25),
    ('{"risk": 0.7', 0.7),                      # the paper's prompt omits the closing brace
    ("{'risk': 0.3}", 0.3),                     # single quotes
    ('{"Risk": 0.4}', 0.4),                     # any case
    ('{"risk": "0.55"}', 0.55),                 # quoted number
    ("risk = 0.2", 0.2),
    ('{"risk": 1}', 1.0),
    ('{"risk": 0}', 0.0),                       # a real zero is a valid zero
    ('{"risk": 5e-1}', 0.5),
    ('{"risk": .35}', 0.35),
    # percentages
    ('{"risk": 70%}', 0.7),
    ('{"risk": "70 %"}', 0.7),
    ('{"risk": 150%}', 1.0),
    # out of range -> clipped
    ('{"risk": 1.5}', 1.0),
    ('{"risk": 7}', 1.0),
    ('{"risk": -0.2}', 0.0),
    # several values -> the last valid one
    ('{"risk": 0.1} {"risk": 0.9}', 0.9),
    ('{"risk": 0.2, "risk": 0.6}', 0.6),
    ('{"risk": 0.3} then {"risk": NaN}', 0.3),
    ('{"risk": 0.4}\n{"risk": "high"}', 0.4),
    # bare numbers
    ("0.65", 0.65),
    ("  42%  ", 0.42),
    # no estimate: never 0, never a crash
    ("", NO),
    ("   \n", NO),
    ('{"risk": NaN}', NO),
    ('{"risk": "nan"}', NO),
    ('{"risk": null}', NO),
    ('{"risk": Infinity}', NO),
    ('{"risk": -inf}', NO),
    ("The scene looks safe to me.", NO),
    ("I estimate about 0.3 overall.", NO),      # prose with a number but no risk key
    ('{"risk": 0.', NO),                        # cut short by the token budget
    ('{"risk": 0,7}', NO),                      # decimal comma: not silently 0
    ('{"collision_risk": 0.8}', NO),            # another key
    ('{"risky": 0.8}', NO),
    ('{"risk": "high"}', NO),
    ("\x00\x02H\x02H", NO),                     # random-weight model garbage
]


@pytest.mark.parametrize(("text", "expected"), CASES)
def test_parse_table(text, expected):
    parsed = parse_risk(text)
    assert isinstance(parsed, ParsedRisk)
    if expected is NO:
        assert not parsed.valid
        assert parsed.risk is None
        assert parsed.reason.startswith("no_estimate")
    else:
        assert parsed.valid, parsed.reason
        assert parsed.risk == pytest.approx(expected)


def test_reasons_name_the_rule():
    assert parse_risk('{"risk": 70%}').reason == "percent"
    assert parse_risk('{"risk": 1.5}').reason == "clipped"
    assert parse_risk('{"risk": 0.5}').reason == "ok"
    assert "empty" in parse_risk("").reason


@pytest.mark.parametrize("bad", [None, 0.5, b'{"risk": 0.5}', ["x"]])
def test_non_text_is_no_estimate(bad):
    parsed = parse_risk(bad)
    assert not parsed.valid and parsed.risk is None


@given(st.text(max_size=200))
def test_never_raises_and_stays_in_range(text):
    parsed = parse_risk(text)
    assert parsed.valid == (parsed.risk is not None)
    if parsed.valid:
        assert math.isfinite(parsed.risk) and 0.0 <= parsed.risk <= 1.0


@given(st.floats(min_value=-10, max_value=10, allow_nan=False), st.text(max_size=30))
def test_prefix_prose_does_not_change_the_value(x, prefix):
    prefix = prefix.replace("risk", "").replace("Risk", "").replace("RISK", "")
    parsed = parse_risk(f'{prefix} {{"risk": {x!r}}}')
    assert parsed.valid
    assert parsed.risk == pytest.approx(min(1.0, max(0.0, x)))
