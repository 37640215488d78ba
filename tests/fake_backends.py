"""Small in-process risk backends with scripted behaviour, for system-level tests."""

import threading
import time

from alphaadj_drake.models.base import RiskModel, RiskResult
from alphaadj_drake.models.oracle import OracleRiskModel


class ConstantRisk(RiskModel):
    name = "constant"
    needs_image = False

    def __init__(self, risk=0.2, sleep_s=0.0):
        self.risk, self.sleep_s, self.calls = risk, sleep_s, 0

    def estimate(self, query):
        self.calls += 1
        if self.sleep_s:
            time.sleep(self.sleep_s)
        return RiskResult.ok(self.risk)


class ScriptedRisk(RiskModel):
    """Answers from a list in call order: a float is a valid risk, None is 'no estimate',
    an Exception instance is raised."""

    name = "scripted"
    needs_image = False

    def __init__(self, script, default=None):
        self.script, self.default, self.calls = list(script), default, 0

    def estimate(self, query):
        item = self.script[self.calls] if self.calls < len(self.script) else self.default
        self.calls += 1
        if isinstance(item, Exception):
            raise item
        if item is None:
            return RiskResult.invalid("no_estimate", raw="I cannot tell.")
        return RiskResult.ok(item)


class SlowOracle(OracleRiskModel):
    """The oracle, taking ``sleep_s`` of wall time per answer."""

    name = "slow-oracle"
    runs_inline = False   # a slow backend belongs on the worker thread: the block waits for it

    def __init__(self, sleep_s):
        self.sleep_s = sleep_s

    def estimate(self, query):
        time.sleep(self.sleep_s)
        return super().estimate(query)


class HangingRisk(RiskModel):
    """Never answers until released."""

    name = "hanging"
    needs_image = False

    def __init__(self):
        self.release = threading.Event()

    def estimate(self, query):
        self.release.wait(30.0)
        return RiskResult.ok(0.0)

    def close(self):
        self.release.set()
