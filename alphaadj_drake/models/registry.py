"""Risk backends by name: ``oracle`` (= ``oracle_predictive``), ``oracle_geometric``,
``embedded``, ``tiny``, ``llava:PATH``, ``http://HOST:PORT[/v1]``, and ``blind:<spec>`` (the
backend fed a constant grey frame: what it knows without seeing)."""

from __future__ import annotations

import functools

from alphaadj_drake.models.base import RiskModel

RISK_SPEC_HELP = ("oracle | oracle_geometric | oracle_predictive | embedded | tiny | llava:PATH | "
                  "http://HOST:PORT[/v1] | blind:<one of these>")


def default_llava_mode(backend: str):
    """The LLaVA mode that yields estimates: 'score' for tiny (its random weights never generate
    valid JSON), 'generate' (the paper's strict JSON) for a real llava; None for the others."""
    return {"tiny": "score", "llava": "generate"}.get(backend)


def make_risk_model(spec: str, **options) -> RiskModel:
    """Build a backend from its spec string; ValueError names the field and the fix."""
    if not isinstance(spec, str) or not spec.strip():
        raise ValueError(f"risk must be one of {RISK_SPEC_HELP}, got {spec!r}")
    spec = spec.strip()
    if spec.startswith("blind:"):
        from alphaadj_drake.models.blind import BlindRiskModel
        inner = spec.split(":", 1)[1]
        if not inner or inner.startswith("blind:"):
            raise ValueError(f"risk {spec!r}: name one backend after 'blind:', e.g. "
                             "blind:embedded")
        return BlindRiskModel(make_risk_model(inner, **options))
    oracle = _oracle_class(spec)
    if oracle is not None:
        return oracle()
    if spec == "embedded" or spec.startswith("embedded:"):
        from alphaadj_drake.models.embedded import EmbeddedRiskModel
        path = spec.split(":", 1)[1] if ":" in spec else None
        return EmbeddedRiskModel.load(path)
    if spec == "tiny" or spec.startswith("llava:"):
        from alphaadj_drake.models.llava import LlavaRiskModel
        if spec == "tiny":
            options["mode"] = options.get("mode") or default_llava_mode("tiny")
            return LlavaRiskModel.tiny(**options)
        path = spec.split(":", 1)[1]
        if not path:
            raise ValueError("risk llava:PATH needs a local model folder after 'llava:'")
        return LlavaRiskModel.from_folder(path, **options)
    if spec.startswith(("http://", "https://")):
        from alphaadj_drake.models.http_client import HttpRiskModel
        return HttpRiskModel(spec, **options)
    raise ValueError(f"unknown risk backend {spec!r}: use one of {RISK_SPEC_HELP}")


def _oracle_class(spec: str):
    """The oracle class a spec names, or None. The oracle is the privileged, predictive label
    (what the embedded model is trained on)."""
    from alphaadj_drake.models import oracle
    return {"oracle": oracle.PredictiveOracleRiskModel,
            "oracle_predictive": oracle.PredictiveOracleRiskModel,
            "oracle_geometric": oracle.GeometricOracleRiskModel}.get(spec)


def answers_every_query(spec: str) -> bool:
    """Whether the backend of ``spec`` answers every query validly by construction
    (RiskModel.answers_every_query), known without building it: only the oracles do."""
    oracle = _oracle_class(spec)
    return oracle is not None and oracle.answers_every_query


@functools.cache
def shared_risk_model(spec: str) -> RiskModel:
    """One backend per spec in this process, for batch workers that reuse it across rollouts
    (the Monte-Carlo, the calibration); callers must not close it."""
    return make_risk_model(spec)
