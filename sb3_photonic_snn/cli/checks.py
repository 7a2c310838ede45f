"""Every value of a hyperparameter entry, checked before any work starts: a run fails at once with one
line naming the key, not hours in with a traceback."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from sb3_photonic_snn.cli.config import SCHEDULE, ConfigError, parse_dict_string
from sb3_photonic_snn.pipeline.hardware_config import HardwareConfig, is_number, is_whole

POLICIES = ("SpikingMlpPolicy", "SpikingMultiInputPolicy", "MlpPolicy", "MultiInputPolicy", "CnnPolicy")
NOISE_TYPES = (None, "none", "normal", "ornstein-uhlenbeck")


def _at_least(low: float, whole: bool = True) -> Callable[[Any], bool]:
    return lambda v: (is_whole(v) if whole else is_number(v)) and v >= low


def _in_unit(value: Any) -> bool:
    return is_number(value) and 0 < value <= 1


def _train_freq(value: Any) -> bool:
    if isinstance(value, list | tuple):
        return len(value) == 2 and _at_least(1)(value[0]) and value[1] in ("step", "episode")
    return _at_least(1)(value)


TD3_CHECKS: dict[str, tuple[Callable[[Any], bool], str]] = {
    "n_timesteps": (_at_least(1), "a whole number >= 1"),
    "learning_rate": (
        lambda v: (is_number(v) and v > 0) or (isinstance(v, str) and SCHEDULE.fullmatch(v) is not None),
        "a finite number > 0 or a schedule lin_<value>",
    ),
    "gamma": (_in_unit, "a number in (0, 1]"),
    "tau": (_in_unit, "a number in (0, 1]"),
    "buffer_size": (_at_least(1), "a whole number >= 1"),
    "learning_starts": (_at_least(0), "a whole number >= 0"),
    "batch_size": (_at_least(1), "a whole number >= 1"),
    "train_freq": (_train_freq, "a whole number >= 1 or [n, 'step'|'episode']"),
    "gradient_steps": (lambda v: is_whole(v) and (v >= 1 or v == -1), "a whole number >= 1, or -1"),
    "policy_delay": (_at_least(1), "a whole number >= 1"),
    "target_policy_noise": (_at_least(0, whole=False), "a finite number >= 0"),
    "target_noise_clip": (_at_least(0, whole=False), "a finite number >= 0"),
    "noise_std": (_at_least(0, whole=False), "a finite number >= 0"),
    "noise_type": (lambda v: v in NOISE_TYPES, f"one of {NOISE_TYPES[1:]}"),
    "policy": (lambda v: v in POLICIES, f"one of {POLICIES}"),
}


def check_entry(entry: dict[str, Any], where: str) -> None:
    """ConfigError for the first value out of its domain (keys are checked by ``config.validate``)."""
    _check_all(entry, TD3_CHECKS, "", where)
    hardware = HardwareConfig.parse(entry.get("hardware"), where)
    if hardware.margin and (hardware.mode != "static" or entry.get("fast") is False):
        raise ConfigError(
            f"hardware.margin works in static fine-tuning on the fast path (mode: static, fast: true), "
            f"got mode {hardware.mode!r}, fast {entry.get('fast', True)!r} (in {where})"
        )
    _check_layers(entry, hardware, where)


def _check_layers(entry: dict[str, Any], hardware: HardwareConfig, where: str) -> None:
    """``hardware.layers`` indexes layers of the actor the entry builds (its ``net_arch``; the spiking
    policy's default when it names none), and ``layer_stagger`` maps the last of them within the
    fine-tuning steps."""
    layers = hardware.layers
    kwargs = parse_dict_string("policy_kwargs", entry.get("policy_kwargs") or {}) or {}
    arch = kwargs.get("net_arch") or [16, 16]
    n = len(arch["pi"] if isinstance(arch, dict) else arch) + 1
    for layer in layers if isinstance(layers, tuple) else []:
        if not -n <= layer < n:
            raise ConfigError(
                f"hardware.layers: layer {layer} is not a layer of this actor: choose 0 (L1) .. {n - 1} "
                f"(the output layer), or -1 (in {where})"
            )
    chosen = range(n) if layers == "all" else [] if layers == "mzi" else layers
    mzi = kwargs.get("mzi_layer", "auto")
    later = len({int(i) % n for i in chosen} | {1 if mzi == "auto" else mzi}) - 1  # after the first
    staggered = hardware.layer_stagger * later
    if staggered and hardware.finetune_steps is not None and staggered >= hardware.finetune_steps:
        raise ConfigError(
            f"hardware.layer_stagger maps the last layer {staggered} steps after the MZI layer, past the "
            f"{hardware.finetune_steps} steps of fine-tuning: lower it or fine-tune longer (in {where})"
        )


def _check_all(block: dict[str, Any], checks: dict, prefix: str, where: str) -> None:
    for key, (ok, expected) in checks.items():
        if key in block and not ok(block[key]):
            raise ConfigError(f"{prefix}{key} must be {expected}, got {block[key]!r} (in {where})")
