"""What the commands share: argument types, the --params loader, help formatting."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path


def non_negative_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {text!r}") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {v}")
    return v


def positive_int(text: str) -> int:
    v = non_negative_int(text)
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {v}")
    return v


def positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"expected a finite number > 0, got {text!r}")
    return v


def add_unicycle_option(parser: argparse.ArgumentParser) -> None:
    """--unicycle MODE: the u_safe -> (v, omega) conversion, over the params file's."""
    from alphaadj_drake.params import UNICYCLE_MODES, UnicycleParams
    parser.add_argument("--unicycle", choices=UNICYCLE_MODES, default=None,
                        help="u_safe -> (v, omega) conversion (default: the params file's "
                             f"unicycle.mode, {UnicycleParams().mode}; heading is the paper's)")


def load_params(path, *, option: str = "--params"):
    """AlphaAdjParams from a YAML file (fields as in params.py), or the defaults.

    ValueError names the file, the field (section.field) and, for an unknown one, the
    section's valid fields, as the scenario loader does.
    """
    from alphaadj_drake.params import AlphaAdjParams
    if path is None:
        return AlphaAdjParams()
    import yaml
    from pydrake.common.yaml import yaml_load_typed

    from alphaadj_drake.scenarios.schema import _check_raw
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"{option}: file {str(p)!r} does not exist")
    text = p.read_text()
    try:
        raw = yaml.safe_load(text)
    except yaml.YAMLError as e:
        raise ValueError(f"{option} {p}: not valid YAML: {e}") from None
    try:
        _check_raw(AlphaAdjParams, raw, "", f"{option} {p}")
    except ValueError as e:
        raise ValueError(str(e).replace("AlphaAdjParams has", "the sections are")) from None
    if raw is None:  # an empty file: no overrides
        return AlphaAdjParams()
    try:
        params = yaml_load_typed(schema=AlphaAdjParams, data=text, defaults=AlphaAdjParams())
    except Exception as e:  # pydrake raises RuntimeError / ValueError
        raise ValueError(f"{option} {p}: {e}") from None
    try:
        return params.validate()
    except ValueError as e:
        raise ValueError(f"{option} {p}: {e}") from None

STALE_WARN_FRACTION = 0.5   # a run stale for more than this share of its steps gets a WARNING


class DefaultsHelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Shows '(default: X)' where there is a default to show (not None, not a False flag)."""

    def _get_help_string(self, action):
        if action.default is None or action.default is False:
            return action.help
        return super()._get_help_string(action)

def method_queries_risk(method: str, params) -> bool:
    """True when the method queries the risk backend (every method but the fixed alphas)."""
    from alphaadj_drake.diagrams.navigation import parse_method
    return parse_method(method, params).queries_risk


def risk_kind(backend: str) -> str:
    """'embedded', 'oracle', 'tiny', 'llava' or 'http' from a risk spec or a backend's name."""
    b = str(backend).strip()
    if b.startswith(("http:", "https:")):
        return "http"
    return b.split(":", 1)[0] or "?"

SHOW_DEFAULTS = ("run", "reproduce", "render", "serve", "scenarios")


class RawDescriptionDefaultsHelpFormatter(DefaultsHelpFormatter,
                                          argparse.RawDescriptionHelpFormatter):
    """DefaultsHelpFormatter that keeps the description's line breaks."""


def show_defaults(parser: argparse.ArgumentParser, formatter=DefaultsHelpFormatter) -> None:
    """--help gives each option's default (options without help get one that shows it)."""
    parser.formatter_class = formatter
    for action in parser._actions:
        if action.help is None and action.option_strings \
                and action.default is not None and action.default is not False:
            action.help = "(default: %(default)s)"



def print_risk_metrics(name: str, m: dict) -> None:
    """One line of the embedded model's figures (train-risk, eval-risk)."""
    print(f"{name:40s} n {m['n']:5d}  MAE {m['mae']:.3f}  Spearman rho {m['spearman']:.3f}")


def error(msg: str) -> int:
    """Print a command's error and return its exit status 2."""
    print(f"error: {msg}", file=sys.stderr)
    return 2
