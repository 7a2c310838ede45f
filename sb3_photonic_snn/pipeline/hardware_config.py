"""The hardware block of a hyperparameter entry as one frozen, typed object: :class:`HardwareConfig`.

Every key lives here once, with its type, default, domain and a one-line doc.  The yaml's ``hardware:``
block, ``-params hardware.KEY:VALUE`` and Python all parse into it at one boundary,
:meth:`HardwareConfig.parse`, where a bad value is a :class:`ConfigError` that names the key; the pipeline
below takes the object.  The table of keys in ``docs/cli.md`` is generated from these fields.
"""

from __future__ import annotations

import dataclasses
import math
import re
import types
from collections.abc import Callable, Mapping
from typing import Any

from sb3_photonic_snn.calibration import check_calibration_kwargs
from sb3_photonic_snn.mzi_layers import HARDWARE_MODES
from sb3_photonic_snn.photonics import PRESETS, TOPOLOGIES
from sb3_photonic_snn.photonics.tiles import REPROGRAM_S

__all__ = ["IMPORT_PATH", "MAPPINGS", "ConfigError", "HardwareConfig", "is_number", "is_whole", "keys_table"]


class ConfigError(ValueError):
    """A problem with a hyperparameter file or override, phrased for the command line."""


# a driver's module:factory, or a chip server's grpc[s]://host:port
IMPORT_PATH = re.compile(r"[A-Za-z_][\w.]*:[A-Za-z_]\w*|grpcs?://[\w.\-\[\]:]+")

# the model's own flags (safe_zip.MODEL_FLAGS) that the hardware block sets, by the block's key: an
# entry sets them there, not among TD3's keys (pipeline.hybrid)
MODEL_FLAGS_OF = {"margin": "threshold_margin", "live_reads": "live_reads"}

# How the hybrid pipeline maps L2 onto the chip; the block's own keys override a preset's.
MAPPINGS: dict[str, dict[str, Any]] = {
    # the project's best: L2 trained in the chip's phases, programmed with an offset table measured in
    # situ, then Newton steps and a short SPGD refinement; fine-tuning against the chip's measured read
    # noise (the paper's metric 0.34 % against 1.27 % for exact fine-tuning, 6 paired Pendulum-v1 seeds:
    # docs/benchmarks/pipeline.md; the MuJoCo entries keep exact fine-tuning, as measured there)
    "best": {
        "hardware_aware": True,
        "read_noise": True,
        "calibration": {"offsets": "characterize", "iterations": 500},
    },
    # the paper's procedure: a software-trained L2, SPGD from random voltages, exact fine-tuning
    "paper": {
        "hardware_aware": False,
        "read_noise": False,
        "calibration": {"init": "random", "iterations": 2000},
    },
}


def is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def is_whole(value: Any) -> bool:
    """An int, or a float with an integral value (the zoo writes 1e6)."""
    return is_number(value) and float(value).is_integer()


def _count(low: int) -> Callable[[Any], bool]:
    return lambda v: is_whole(v) and v >= low


def _flag(value: Any) -> bool:
    return isinstance(value, bool)


def _one_of(choices: tuple) -> Callable[[Any], bool]:
    return lambda v: isinstance(v, str) and v in choices


def _layers(value: Any) -> bool:
    if isinstance(value, str):
        return value in ("mzi", "all")
    return isinstance(value, list) and len(value) > 0 and all(is_whole(i) for i in value)


def _setting(default: Any, doc: str, check: Callable[[Any], bool], expected: str) -> Any:
    """A field of :class:`HardwareConfig`: its default, one-line doc, domain test and domain in words
    (a mapping default is given by a factory, as dataclasses want)."""
    metadata = {"doc": doc, "check": check, "expected": expected}
    if isinstance(default, Mapping):
        return dataclasses.field(
            default_factory=lambda: types.MappingProxyType(dict(default)), metadata=metadata
        )
    return dataclasses.field(default=default, metadata=metadata)


_TOPOLOGIES = f"one of {TOPOLOGIES}"
_BOOL = "true or false"


@dataclasses.dataclass(frozen=True)
class HardwareConfig:
    """The hardware block of a hybrid run, parsed and checked (:meth:`parse`); frozen.

    Each field's doc, default and domain are in its metadata; ``docs/cli.md``'s table is made of them
    (:func:`keys_table`).  ``hardware_aware``, ``read_noise`` and ``calibration`` default to the
    ``mapping`` preset's (:data:`MAPPINGS`); :meth:`parse` fills them in.
    """

    mapping: str = _setting(
        "best",
        "the mapping preset (the table above): `best` or `paper`",
        _one_of(tuple(MAPPINGS)),
        f"one of {sorted(MAPPINGS)}",
    )
    topology: str = _setting(
        "paper", "the simulated chip's mesh: `paper` or `svd`", _one_of(TOPOLOGIES), _TOPOLOGIES
    )
    preset: str = _setting(
        "typical", "the simulated chip's preset of non-idealities", _one_of(PRESETS), f"one of {PRESETS}"
    )
    chip_seed: int = _setting(0, "seed of the simulated chip", _count(0), "a whole number >= 0")
    finetune_steps: int | None = _setting(
        None,
        "the run's last steps, with the chip in the loop (the yaml entries set it)",
        _count(0),
        "a whole number >= 0",
    )
    map_step: int | None = _setting(
        None,
        "instead of `finetune_steps`: the step of the mapping (both given must add up to the run's steps)",
        _count(0),
        "a whole number >= 0",
    )
    mode: str = _setting(
        "static",
        "`static` (the calibrated matrix) or `live` (every forward measured on the chip)",
        _one_of(HARDWARE_MODES),
        " or ".join(repr(m) for m in HARDWARE_MODES),
    )
    hardware_aware: bool = _setting(
        MAPPINGS["best"]["hardware_aware"],
        "`true`: train the MZI layer, and every layer `layers` adds, in the topology's phase "
        "parametrization (each tile's with `tile_size`) from the start or from the checkpoint `-i` "
        "continues (`model.enable_hardware_aware`); default from `mapping` (`best`: true, `paper`: false)",
        _flag,
        _BOOL,
    )
    read_noise: bool = _setting(
        MAPPINGS["best"]["read_noise"],
        "`true`: fine-tuning with a static chip layer adds the chip's measured read noise to its "
        "output in the actor's updates (`model.train_with_read_noise`); default from `mapping` "
        "(`best`: true, `paper`: false)",
        _flag,
        _BOOL,
    )
    margin: float = _setting(
        0.0,
        "a weight > 0 of a hinge that keeps the chip-fed LIF membranes out of the band where the "
        "live chip's noise flips a spike (static mode, fast path; `model.threshold_margin`); 0: off",
        lambda v: is_number(v) and v >= 0,
        "a finite number >= 0",
    )
    live_reads: int = _setting(
        1,
        "readouts the live chip averages into each forward (`model.live_reads`): read noise falls as "
        "1/sqrt(R), time and energy per forward grow R times",
        _count(1),
        "a whole number >= 1 (readouts averaged per live forward)",
    )
    digital: bool = _setting(
        False,
        "`true`: each chip layer gets a digital side, a per-output gain and bias after the chip's "
        "reading, trained with the actor (`model.chip_digital`): with every layer on chips, the only part "
        "of the actor that still learns",
        _flag,
        _BOOL,
    )
    tile_size: int | None = _setting(
        None,
        "L2 on tiles of `tile_size` x `tile_size` simulated chips (one chip per tile, seeds "
        "`chip_seed + k` row-major); none: one chip of L2's size",
        _count(1),
        "a whole number >= 1 (the N of the N x N tiles)",
    )
    reprogram: bool = _setting(
        False,
        "with `tile_size`: one chip reprogrammed per tile instead of a chip each (static mode only)",
        _flag,
        _BOOL,
    )
    reprogram_s: float = _setting(
        REPROGRAM_S,
        "seconds per reprogramming of that chip, settling included (for the latency)",
        lambda v: is_number(v) and v >= 0,
        "a finite number >= 0 (seconds)",
    )
    layers: str | tuple[int, ...] = _setting(
        "mzi",
        "which actor layers go on chips: `mzi` (L2 alone), `all`, or a list of indices (0 = L1, "
        "-1 = the output layer), each other layer on simulated chips of its own (seeds from "
        "`chip_seed + 1000 (layer + 1)`); not with `backend`",
        _layers,
        "'mzi' (the MZI layer only), 'all', or a list of layer indices (0 = L1, -1 = the output layer)",
    )
    layer_stagger: int = _setting(
        0,
        "steps between the mappings of `layers`, in their order; the last must fall within `finetune_steps`",
        _count(0),
        "a whole number >= 0 (steps between the layers' mappings)",
    )
    layers_topology: str | None = _setting(
        None,
        "the topology of the chips of the layers other than the MZI layer; none: `topology`",
        _one_of(TOPOLOGIES),
        _TOPOLOGIES,
    )
    backend: str | None = _setting(
        None,
        "the lab's chip, `module:factory` or `grpc://host:port`; none: a simulated chip",
        lambda v: isinstance(v, str) and IMPORT_PATH.fullmatch(v) is not None,
        "a driver's import path 'module:factory' or a chip server 'grpc://host:port'",
    )
    calibration: Mapping[str, Any] = _setting(
        MAPPINGS["best"]["calibration"],
        "keyword arguments of `spgd_calibrate` and `min_cosine`, merged over the `mapping` preset's",
        lambda v: v is None or isinstance(v, Mapping),
        "a mapping or a dict(...) string",
    )

    # --- the one boundary ----------------------------------------------------------------------------

    @classmethod
    def keys(cls) -> frozenset[str]:
        """Every key a hardware block may hold."""
        return frozenset(f.name for f in dataclasses.fields(cls))

    @classmethod
    def parse(
        cls, block: Mapping[str, Any] | HardwareConfig | None, where: str = "the hardware block"
    ) -> HardwareConfig:
        """The block (a yaml mapping, the overrides' result, or a config already parsed) checked key by
        key, its ``mapping`` preset filled in, and the keys that rule each other out refused: a
        :class:`ConfigError` naming the first bad key and ``where`` it came from."""
        if isinstance(block, HardwareConfig):
            return block
        if block is None:
            block = {}
        if not isinstance(block, Mapping):
            raise ConfigError(f"'hardware' must be a mapping in {where}")
        unknown = sorted(set(block) - cls.keys())
        if unknown:
            raise ConfigError(f"unknown hardware setting(s) {unknown} in {where}")
        fields = {f.name: f for f in dataclasses.fields(cls)}
        for key, value in block.items():
            meta = fields[key].metadata
            if value is not None or fields[key].default is not None:
                if not meta["check"](value):
                    raise ConfigError(
                        f"hardware.{key} must be {meta['expected']}, got {value!r} (in {where})"
                    )
        values = dict(block)
        preset = MAPPINGS[values.get("mapping", "best")]
        calibration = {**preset["calibration"], **(values.get("calibration") or {})}
        values = {**preset, **values, "calibration": types.MappingProxyType(calibration)}
        for key in ("chip_seed", "finetune_steps", "map_step", "live_reads", "tile_size", "layer_stagger"):
            if values.get(key) is not None:
                values[key] = int(values[key])  # the zoo writes 1e5
        for key in ("margin", "reprogram_s"):
            if key in values:
                values[key] = float(values[key])
        if isinstance(values.get("layers"), list):
            values["layers"] = tuple(int(i) for i in values["layers"])
        config = cls(**values)
        config._check_together(where)
        return config

    def _check_together(self, where: str) -> None:
        """The keys that rule each other out, and the calibration settings (by the calibration's own
        check)."""
        rules = [
            (self.reprogram and self.mode == "live",
             f"hardware.reprogram (one chip reprogrammed per tile) runs in static mode only (in {where})"),
            (self.tile_size and self.backend,
             f"hardware.tile_size builds simulated tiles: it does not go with hardware.backend (in {where})"),
            (self.layers != "mzi" and self.backend,
             "hardware.layers puts more layers on simulated chips: it does not go with hardware.backend "
             f"(a lab's driver computes the MZI layer; in {where})"),
        ]  # fmt: skip
        for broken, message in rules:
            if broken:
                raise ConfigError(message)
        try:
            check_calibration_kwargs(dict(self.calibration), phase_start=self.hardware_aware)
        except (ValueError, TypeError) as err:
            raise ConfigError(f"hardware.calibration in {where}: {err}") from err

    def as_dict(self) -> dict[str, Any]:
        """Plain values (lists, dicts), for ``summary.json`` and ``config.yml``."""
        out = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        out["calibration"] = dict(self.calibration)
        if isinstance(self.layers, tuple):
            out["layers"] = list(self.layers)
        return out

    def replace(self, **changes: Any) -> HardwareConfig:
        """A copy with ``changes``, checked as :meth:`parse` checks a block."""
        return HardwareConfig.parse({**self.as_dict(), **changes}, "a derived hardware config")


def keys_table() -> str:
    """The markdown table of the hardware keys: name, default, meaning (for ``docs/cli.md``)."""
    rows = ["| `hardware.` key | default | meaning |", "|---|---|---|"]
    for f in dataclasses.fields(HardwareConfig):
        default = f.default
        if f.name in ("hardware_aware", "read_noise", "calibration"):
            shown = "from `mapping`"
        elif default is None:
            shown = "none"
        else:
            shown = f"`{str(default).lower() if isinstance(default, bool) else default}`"
        rows.append(f"| `{f.name}` | {shown} | {f.metadata['doc']} |")
    return "\n".join(rows)  # pragma: no mutate (mutmut 3.3 writes "\N" here, a syntax error that hangs it)
