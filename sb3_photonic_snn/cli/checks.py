"""Every value of a hyperparameter entry, checked before any work starts: a run fails at once with one
line naming the key, not hours in with a traceback."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from sb3_photonic_snn.calibration import check_calibration_kwargs
from sb3_photonic_snn.cli.config import (
    IMPORT_PATH,
    SCHEDULE,
    ConfigError,
    parse_dict_string,
    resolve_hardware,
)
from sb3_photonic_snn.mzi_layers import HARDWARE_MODES
from sb3_photonic_snn.photonics import PRESETS, TOPOLOGIES

POLICIES = ("SpikingMlpPolicy", "SpikingMultiInputPolicy", "MlpPolicy", "MultiInputPolicy", "CnnPolicy")
NOISE_TYPES = (None, "none", "normal", "ornstein-uhlenbeck")


def _number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def _whole(value: Any) -> bool:
    """An int, or a float with an integral value (the zoo writes 1e6)."""
    return _number(value) and float(value).is_integer()


def _at_least(low: float, whole: bool = True) -> Callable[[Any], bool]:
    return lambda v: (_whole(v) if whole else _number(v)) and v >= low


def _in_unit(value: Any) -> bool:
    return _number(value) and 0 < value <= 1


def _train_freq(value: Any) -> bool:
    if isinstance(value, list | tuple):
        return len(value) == 2 and _at_least(1)(value[0]) and value[1] in ("step", "episode")
    return _at_least(1)(value)


TD3_CHECKS: dict[str, tuple[Callable[[Any], bool], str]] = {
    "n_timesteps": (_at_least(1), "a whole number >= 1"),
    "learning_rate": (
        lambda v: (_number(v) and v > 0) or (isinstance(v, str) and SCHEDULE.fullmatch(v) is not None),
        "a finite number > 0 or a schedule lin_<value>",
    ),
    "gamma": (_in_unit, "a number in (0, 1]"),
    "tau": (_in_unit, "a number in (0, 1]"),
    "buffer_size": (_at_least(1), "a whole number >= 1"),
    "learning_starts": (_at_least(0), "a whole number >= 0"),
    "batch_size": (_at_least(1), "a whole number >= 1"),
    "train_freq": (_train_freq, "a whole number >= 1 or [n, 'step'|'episode']"),
    "gradient_steps": (lambda v: _whole(v) and (v >= 1 or v == -1), "a whole number >= 1, or -1"),
    "policy_delay": (_at_least(1), "a whole number >= 1"),
    "target_policy_noise": (_at_least(0, whole=False), "a finite number >= 0"),
    "target_noise_clip": (_at_least(0, whole=False), "a finite number >= 0"),
    "noise_std": (_at_least(0, whole=False), "a finite number >= 0"),
    "noise_type": (lambda v: v in NOISE_TYPES, f"one of {NOISE_TYPES[1:]}"),
    "policy": (lambda v: v in POLICIES, f"one of {POLICIES}"),
}
HARDWARE_CHECKS: dict[str, tuple[Callable[[Any], bool], str]] = {
    "topology": (lambda v: v in TOPOLOGIES, f"one of {TOPOLOGIES}"),
    "preset": (lambda v: v in PRESETS, f"one of {PRESETS}"),
    "chip_seed": (_at_least(0), "a whole number >= 0"),
    "map_step": (_at_least(0), "a whole number >= 0"),
    "finetune_steps": (_at_least(0), "a whole number >= 0"),
    "mode": (lambda v: v in HARDWARE_MODES, " or ".join(repr(m) for m in HARDWARE_MODES)),
    "hardware_aware": (lambda v: isinstance(v, bool), "true or false"),
    "read_noise": (lambda v: isinstance(v, bool), "true or false"),
    "margin": (_at_least(0, whole=False), "a finite number >= 0"),
    "live_reads": (_at_least(1), "a whole number >= 1 (readouts averaged per live forward)"),
    "tile_size": (_at_least(1), "a whole number >= 1 (the N of the N x N tiles)"),
    "reprogram": (lambda v: isinstance(v, bool), "true or false"),
    "reprogram_s": (_at_least(0, whole=False), "a finite number >= 0 (seconds)"),
    "layers": (
        lambda v: v in ("mzi", "all") or (isinstance(v, list) and len(v) > 0 and all(_whole(i) for i in v)),
        "'mzi' (the MZI layer only), 'all', or a list of layer indices (0 = L1, -1 = the output layer)",
    ),
    "layer_stagger": (_at_least(0), "a whole number >= 0 (steps between the layers' mappings)"),
    "layers_topology": (lambda v: v in TOPOLOGIES, f"one of {TOPOLOGIES}"),
    "backend": (
        lambda v: isinstance(v, str) and IMPORT_PATH.fullmatch(v) is not None,  # what -params keeps a string
        "a driver's import path 'module:factory' or a chip server 'grpc://host:port'",
    ),
}

# every key a hardware block may hold: those with a domain above, and the two checked on their own (the
# mapping preset's name, and the calibration's settings by check_calibration_kwargs)
HARDWARE_KEYS = frozenset(HARDWARE_CHECKS) | {"mapping", "calibration"}


def check_entry(entry: dict[str, Any], where: str) -> None:
    """ConfigError for the first value out of its domain (keys are checked by ``config.validate``)."""
    _check_all(entry, TD3_CHECKS, "", where)
    hardware = resolve_hardware(entry.get("hardware") or {})
    _check_all(hardware, HARDWARE_CHECKS, "hardware.", where)
    if hardware.get("margin") and (hardware.get("mode", "static") != "static" or entry.get("fast") is False):
        raise ConfigError(
            f"hardware.margin works in static fine-tuning on the fast path (mode: static, fast: true), "
            f"got mode {hardware.get('mode', 'static')!r}, fast {entry.get('fast', True)!r} (in {where})"
        )
    if hardware.get("reprogram") and hardware.get("mode", "static") == "live":
        raise ConfigError(
            f"hardware.reprogram (one chip reprogrammed per tile) runs in static mode only (in {where})"
        )
    if hardware.get("tile_size") and hardware.get("backend"):
        raise ConfigError(
            f"hardware.tile_size builds simulated tiles: it does not go with hardware.backend (in {where})"
        )
    if hardware.get("layers", "mzi") != "mzi" and hardware.get("backend"):
        raise ConfigError(
            "hardware.layers puts more layers on simulated chips: it does not go with hardware.backend "
            f"(a lab's driver computes the MZI layer; in {where})"
        )
    if hardware.get("tile_size") and hardware.get("hardware_aware"):
        raise ConfigError(
            "hardware.tile_size puts L2 on tiles, which hardware-aware training (one chip's phases) cannot "
            f"train: set hardware.hardware_aware: false (in {where})"
        )
    _check_layers(entry, hardware, where)
    calibration = hardware["calibration"]
    try:
        check_calibration_kwargs(calibration, phase_start=bool(hardware.get("hardware_aware")))
    except (ValueError, TypeError) as err:
        raise ConfigError(f"hardware.calibration in {where}: {err}") from err


def _check_layers(entry: dict[str, Any], hardware: dict[str, Any], where: str) -> None:
    """``hardware.layers`` indexes layers of the actor the entry builds (its ``net_arch``; the spiking
    policy's default when it names none), and ``layer_stagger`` maps the last of them within the
    fine-tuning steps."""
    layers = hardware.get("layers", "mzi")
    kwargs = parse_dict_string("policy_kwargs", entry.get("policy_kwargs") or {}) or {}
    arch = kwargs.get("net_arch") or [16, 16]
    n = len(arch["pi"] if isinstance(arch, dict) else arch) + 1
    for layer in layers if isinstance(layers, list) else []:
        if not -n <= layer < n:
            raise ConfigError(
                f"hardware.layers: layer {layer} is not a layer of this actor: choose 0 (L1) .. {n - 1} "
                f"(the output layer), or -1 (in {where})"
            )
    chosen = range(n) if layers == "all" else [] if layers == "mzi" else layers
    mzi = kwargs.get("mzi_layer", "auto")
    later = len({int(i) % n for i in chosen} | {1 if mzi == "auto" else mzi}) - 1  # after the first
    staggered = int(hardware.get("layer_stagger", 0)) * later
    if staggered and "finetune_steps" in hardware and staggered >= int(hardware["finetune_steps"]):
        raise ConfigError(
            f"hardware.layer_stagger maps the last layer {staggered} steps after the MZI layer, past the "
            f"{hardware['finetune_steps']} steps of fine-tuning: lower it or fine-tune longer (in {where})"
        )


def _check_all(block: dict[str, Any], checks: dict, prefix: str, where: str) -> None:
    for key, (ok, expected) in checks.items():
        if key in block and not ok(block[key]):
            raise ConfigError(f"{prefix}{key} must be {expected}, got {block[key]!r} (in {where})")
