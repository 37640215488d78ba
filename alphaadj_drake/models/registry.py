"""Risk backends by name: ``oracle``, ``embedded``, ``tiny``, ``llava:PATH``, ``http://HOST:PORT[/v1]``."""

from __future__ import annotations

from alphaadj_drake.models.base import RiskModel

RISK_SPEC_HELP = "oracle | embedded | tiny | llava:PATH | http://HOST:PORT[/v1]"


def make_risk_model(spec: str, **options) -> RiskModel:
    """Build a backend from its spec string; ValueError names the field and the fix."""
    if not isinstance(spec, str) or not spec.strip():
        raise ValueError(f"risk must be one of {RISK_SPEC_HELP}, got {spec!r}")
    spec = spec.strip()
    if spec == "oracle":
        from alphaadj_drake.models.oracle import OracleRiskModel
        return OracleRiskModel()
    if spec == "embedded" or spec.startswith("embedded:"):
        from alphaadj_drake.models.embedded import EmbeddedRiskModel
        path = spec.split(":", 1)[1] if ":" in spec else None
        return EmbeddedRiskModel.load(path)
    if spec == "tiny" or spec.startswith("llava:"):
        from alphaadj_drake.models.llava import LlavaRiskModel
        if spec == "tiny":
            return LlavaRiskModel.tiny(**options)
        path = spec.split(":", 1)[1]
        if not path:
            raise ValueError("risk llava:PATH needs a local model folder after 'llava:'")
        return LlavaRiskModel.from_folder(path, **options)
    if spec.startswith(("http://", "https://")):
        from alphaadj_drake.models.http_client import HttpRiskModel
        return HttpRiskModel(spec, **options)
    raise ValueError(f"unknown risk backend {spec!r}: use one of {RISK_SPEC_HELP}")
