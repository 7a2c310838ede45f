"""Hyperparameter files in the rl-zoo style, read without ever evaluating strings.

``policy_kwargs: "dict(net_arch=[400, 300])"`` is parsed by walking its syntax tree: only literals,
lists, tuples, dicts, ``dict(...)`` calls and a few whitelisted names (``nn.ReLU`` ...) are accepted.
"""

from __future__ import annotations

import ast
import copy
import importlib.resources
import inspect
import re
from pathlib import Path
from typing import Any

import yaml
from stable_baselines3 import TD3
from torch import nn

from sb3_photonic_snn.pipeline.hardware_config import (
    IMPORT_PATH,
    MAPPINGS,
    MODEL_FLAGS_OF,
    ConfigError,
    HardwareConfig,
)
from sb3_photonic_snn.safe_zip import MODEL_FLAGS

__all__ = ["IMPORT_PATH", "MAPPINGS", "ConfigError", "apply_overrides", "load_hyperparams", "parse_value"]

# shipped inside the package (a link to the top-level hyperparams/ in a checkout), so that a plain
# `pip install .` finds it as well as an editable install
DEFAULT_YAML = Path(
    str(importlib.resources.files("sb3_photonic_snn") / "hyperparams" / "photonic_snn_td3.yml")
)
NAMES: dict[str, Any] = {
    "True": True,
    "False": False,
    "None": None,
    "nn.ReLU": nn.ReLU,
    "nn.Tanh": nn.Tanh,
    "nn.ELU": nn.ELU,
    "nn.LeakyReLU": nn.LeakyReLU,
}
# what an entry may hold: TD3's own constructor arguments (the rest come from flags), the zoo's keys
# that shape the env and the run, and our hardware block
TD3_KEYS = {
    name for name in inspect.signature(TD3.__init__).parameters
    if name not in {"self", "env", "verbose", "seed", "device", "_init_setup_model", "tensorboard_log"}
} | {"n_timesteps", "noise_type", "noise_std", "hardware"}  # fmt: skip
# the model's own flags, less those the hardware block sets (hardware.margin, hardware.live_reads)
TD3_KEYS |= set(MODEL_FLAGS) - set(MODEL_FLAGS_OF.values())
ZOO_KEYS = {
    "n_envs", "normalize", "env_wrapper", "vec_env_wrapper", "frame_stack", "callback", "monitor_kwargs",
    "env_kwargs",
}  # fmt: skip
# keys whose value may be a "dict(...)" string, parsed without eval (the zoo eval()s them)
DICT_KEYS = ("policy_kwargs", "replay_buffer_kwargs", "monitor_kwargs", "env_kwargs", "normalize")


def _literal(node: ast.AST, text: str) -> Any:
    if isinstance(node, ast.Constant) and isinstance(node.value, int | float | str | bool | type(None)):
        return node.value
    if isinstance(node, ast.List | ast.Tuple):
        items = [_literal(e, text) for e in node.elts]
        return items if isinstance(node, ast.List) else tuple(items)
    if isinstance(node, ast.Dict) and None not in node.keys:  # {**x} unpacks: refused, not dropped
        return {_literal(k, text): _literal(v, text) for k, v in zip(node.keys, node.values, strict=True)}
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub | ast.UAdd):
        value = _literal(node.operand, text)
        if isinstance(value, int | float):
            return -value if isinstance(node.op, ast.USub) else value
    if (
        isinstance(node, ast.Call)
        and isinstance(node.func, ast.Name)
        and node.func.id == "dict"
        and not node.args
        and all(kw.arg is not None for kw in node.keywords)  # dict(**x) unpacks: refused, not dropped
    ):
        return {kw.arg: _literal(kw.value, text) for kw in node.keywords}
    name = ast.unparse(node) if isinstance(node, ast.Name | ast.Attribute) else None
    if name in NAMES:
        return NAMES[name]
    raise ConfigError(
        f"unsupported expression {ast.unparse(node)!r} in {text!r} (only literals and dict(...))"
    )


YAML_WORDS = {"true": True, "false": False, "null": None}
SCHEDULE = re.compile(r"lin_[0-9.]+(e[-+]?[0-9]+)?", re.IGNORECASE)


def parse_value(text: str) -> Any:
    """A Python-literal-like string to a value, without eval; ``true``/``false``/``null`` as in yaml, and
    another bare word is a string (``preset:ideal``)."""
    word = text.strip()
    if SCHEDULE.fullmatch(word) or IMPORT_PATH.fullmatch(word):  # lin_<value>; hardware.backend
        return word
    if word.lower() in YAML_WORDS:
        return YAML_WORDS[word.lower()]
    if word.isidentifier() and word not in NAMES:
        return word
    try:
        tree = ast.parse(text.strip(), mode="eval")
    except SyntaxError as err:
        raise ConfigError(f"cannot parse {text!r}: {err.msg}") from err
    return _literal(tree.body, text)


def parse_kwargs(items: list[str] | None, flag: str) -> dict[str, Any] | None:
    """``key:value ...`` to a dict, each value read by our literal parser (the zoo's ``StoreDict``
    ``eval``s them)."""
    if items is None:
        return None
    out = {}
    for item in items:
        key, sep, raw = item.partition(":")
        if not sep or not key:
            raise ConfigError(f"{flag}: expected key:value, got {item!r}")
        out[key] = parse_value(raw)
    return out


def parse_dict_string(key: str, value: Any) -> Any:
    """A ``dict(...)`` string of one of the ``DICT_KEYS`` to its dict (``normalize`` may also be a bool)."""
    if isinstance(value, str):
        value = parse_value(value)
    if value is None or isinstance(value, dict) or (key == "normalize" and isinstance(value, bool)):
        return value
    raise ConfigError(f"{key} must be a mapping or a dict(...) string, got {value!r}")


def parse_dict_strings(entry: dict[str, Any]) -> dict[str, Any]:
    for key in DICT_KEYS:
        if key in entry:
            entry[key] = parse_dict_string(key, entry[key])
    entry["policy_kwargs"] = entry.get("policy_kwargs") or {}
    return entry


def read_yaml(path: Path, what: str) -> Any:
    """A yaml file's content by ``yaml.safe_load``; a missing or malformed file is a ConfigError."""
    if not path.is_file():
        raise ConfigError(f"{what} not found: {path}")
    try:
        return yaml.safe_load(path.read_text())
    except yaml.YAMLError as err:
        raise ConfigError(f"malformed yaml in {path}: {str(err).splitlines()[0]}") from err


def load_hyperparams(
    env_id: str, path: str | Path | None = None, preset: str | None = None
) -> tuple[dict[str, Any], str]:
    """The entry for ``env_id`` (``ENV:PRESET`` with a preset, else ``ENV`` or the ``default`` entry)
    and a note saying which was used."""
    path = Path(path) if path is not None else DEFAULT_YAML
    if path.suffix not in (".yml", ".yaml"):
        raise ConfigError(f"{path}: hyperparameters come from a .yml file (a python config would be run)")
    data = read_yaml(path, "hyperparameter file")
    if not isinstance(data, dict):
        raise ConfigError(f"malformed yaml in {path}: expected a mapping of env ids")
    key = f"{env_id}:{preset}" if preset else env_id
    if key in data:
        entry, note = data[key], f"hyperparameters: {path.name}[{key}]"
    elif preset:
        known = sorted(k.split(":", 1)[1] for k in data if str(k).startswith(f"{env_id}:"))
        raise ConfigError(
            f"no preset {preset!r} for {env_id} in {path.name}; presets for it: {known or 'none'}"
        )
    elif "default" in data:
        entry, note = data["default"], f"{env_id} is not in {path.name}: using its 'default' entry"
    else:
        raise ConfigError(f"{env_id} is not in {path} and the file has no 'default' entry")
    if not isinstance(entry, dict):
        raise ConfigError(f"malformed yaml in {path}: the entry for {key} is not a mapping")
    entry = copy.deepcopy(entry)
    validate(entry, str(path))
    return parse_dict_strings(entry), note


def validate(entry: dict[str, Any], where: str) -> None:
    unknown = set(entry) - TD3_KEYS - ZOO_KEYS
    if unknown:
        raise ConfigError(f"unknown hyperparameter(s) {sorted(unknown)} in {where}")
    hw = entry.get("hardware", {}) or {}
    if not isinstance(hw, dict):
        raise ConfigError(f"'hardware' must be a mapping in {where}")
    unknown = set(hw) - HardwareConfig.keys()
    if unknown:
        raise ConfigError(f"unknown hardware setting(s) {sorted(unknown)} in {where}")


def apply_overrides(entry: dict[str, Any], overrides: list[str]) -> dict[str, Any]:
    """``key:value`` overrides (``-params``); ``hardware.key:value`` and ``policy_kwargs.key:value``
    reach into those blocks."""
    entry = copy.deepcopy(entry)
    for item in overrides:
        key, sep, raw = item.partition(":")
        if not sep or not key:
            raise ConfigError(f"bad override {item!r}: expected key:value")
        value = parse_value(raw) if raw.strip() else raw
        if key in DICT_KEYS:
            value = parse_dict_string(key, value)
        target, leaf = entry, key
        block, dot, inner = key.partition(".")
        if dot and block in ("hardware", "policy_kwargs"):  # reach into a block: hardware.mode:live
            target = entry.setdefault(block, {}) or {}
            entry[block], leaf = target, inner
        target[leaf] = value
    validate(entry, "the overrides")
    return entry
