"""Throughput, power, efficiency and latency estimates of a weight-stationary MZI layer.

Every figure here comes from a model with stated parameters, not from a measurement; reports label them
"estimate".  The ``paper`` preset reproduces the paper's chip (about 2.5 TOPS, 1.8 W, 19.55 mm^2, 120 ps).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from sb3_photonic_snn.photonics.counts import is_count

C_M_PER_S = 299_792_458.0


@dataclass(frozen=True)
class EnergySpec:
    """Parameters of the energy/latency model (SI units unless the name says otherwise).

    :param n: the matrix size N.
    :param n_heaters: phase shifters on the chip.
    :param modulation_rate_hz: input vectors per second.
    :param heater_power_mw: mean power per heater, when no programmed figure is given.
    :param laser_optical_mw: the laser's optical power.
    :param laser_wall_plug_efficiency: its electrical-to-optical efficiency, in (0, 1].
    :param modulator_mw_per_channel: per input channel.
    :param detector_tia_mw_per_channel: detector and TIA, per output channel.
    :param dac_adc_mw_per_channel: one DAC and one ADC, per channel.
    :param area_mm2: the chip's area.
    :param optical_path_mm: the light's path length through the chip.
    :param group_index: of the waveguides, for the optical latency.
    :param electronics_latency_ps: added to the optical latency.
    """

    n: int = 16
    n_heaters: int = 152
    modulation_rate_hz: float = 4.883e9
    heater_power_mw: float = 4.0  # mean per heater; replaced by the programmed voltages when given
    laser_optical_mw: float = 100.0
    laser_wall_plug_efficiency: float = 0.2
    modulator_mw_per_channel: float = 20.0
    detector_tia_mw_per_channel: float = 10.0
    dac_adc_mw_per_channel: float = 13.25  # one DAC and one ADC per channel
    area_mm2: float = 2.37 * 8.25
    optical_path_mm: float = 8.25
    group_index: float = 4.36
    electronics_latency_ps: float = 0.0

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if not np.isfinite(value) or value < 0:
                raise ValueError(f"EnergySpec.{f.name} must be finite and >= 0, got {value}")
        if self.n < 1 or self.modulation_rate_hz <= 0 or self.area_mm2 <= 0:
            raise ValueError("EnergySpec needs n >= 1, modulation_rate_hz > 0 and area_mm2 > 0")
        if not 0 < self.laser_wall_plug_efficiency <= 1:
            raise ValueError("laser_wall_plug_efficiency must lie in (0, 1]")

    @staticmethod
    def preset(name: str) -> EnergySpec:
        if name == "paper":
            return EnergySpec()
        raise ValueError(f"unknown energy preset {name!r}; choose 'paper'")


def estimate(spec: EnergySpec, heater_power_w: float | None = None, reads: int = 1) -> dict[str, Any]:
    """Model estimates for one chip; ``heater_power_w`` (from the programmed voltages) overrides the
    spec's mean heater power.

    :param spec: the chip's parameters.
    :param heater_power_w: the programmed heaters' total power (None: the spec's mean per heater).
    :param reads: input vectors sent per forward, their readouts averaged (a live layer's
        ``live_reads``): the useful throughput falls ``reads`` times, the energy per op grows as many
        times, and a forward waits ``reads - 1`` more vector periods (``latency_ps["averaging"]``).
    :return: throughput, power by part, efficiency, density, energy per op and latency.
    """
    if not is_count(reads):
        raise ValueError(f"reads must be an int >= 1, got {reads!r}")
    ops = 2 * spec.n**2 * spec.modulation_rate_hz / reads
    heaters = (
        spec.n_heaters * spec.heater_power_mw * 1e-3 if heater_power_w is None else float(heater_power_w)
    )
    power = {
        "heaters_w": heaters,
        "laser_w": spec.laser_optical_mw * 1e-3 / spec.laser_wall_plug_efficiency,
        "modulators_w": spec.n * spec.modulator_mw_per_channel * 1e-3,
        "detectors_tia_w": spec.n * spec.detector_tia_mw_per_channel * 1e-3,
        "dac_adc_w": spec.n * spec.dac_adc_mw_per_channel * 1e-3,
    }
    total = sum(power.values())
    optical_ps = spec.optical_path_mm * 1e-3 * spec.group_index / C_M_PER_S * 1e12
    averaging_ps = (reads - 1) / spec.modulation_rate_hz * 1e12
    return {
        "kind": "estimate",
        "throughput_tops": ops / 1e12,
        "power_w": {**power, "total_w": total},
        "tops_per_w": ops / 1e12 / total,
        "tops_per_mm2": ops / 1e12 / spec.area_mm2,
        "energy_per_op_pj": total / ops * 1e12,
        "latency_ps": {
            "optical": optical_ps,
            "electronics": spec.electronics_latency_ps,
            "averaging": averaging_ps,
            "total": optical_ps + spec.electronics_latency_ps + averaging_ps,
        },
        "reads": reads,
        "spec": dataclasses.asdict(spec),
    }


def tiled_estimate(
    spec: EnergySpec,
    n_tiles: int,
    reprogram: bool = False,
    reprogram_s: float = 0.0,
    heater_power_w: float | None = None,
    reads: int = 1,
) -> dict[str, Any]:
    """Model estimates for a layer on ``n_tiles`` tiles of the chip ``spec`` describes.

    :param spec: one tile's chip.
    :param n_tiles: tiles in the layer.
    :param reprogram: False: one chip per tile, all computing at once (power, area and throughput times
        ``n_tiles``; the latency of one chip). True: one chip reprogrammed per tile, each forward
        ``n_tiles * (reprogram_s + 1 / modulation_rate)``; one chip's power.
    :param reprogram_s: seconds per reprogramming (settling included), when ``reprogram``.
    :param heater_power_w: the programmed heaters' power of all tiles together (None: the spec's mean).
    :param reads: input vectors per forward and tile, their readouts averaged (see :func:`estimate`).
    :return: :func:`estimate`'s fields for the whole layer, plus ``tiles``, ``chips``,
        ``latency_per_forward_s`` and, for a reprogrammed chip, its ``duty`` (time computing / time).
    """
    if n_tiles < 1:
        raise ValueError(f"n_tiles must be >= 1, got {n_tiles}")
    chips = 1 if reprogram else n_tiles
    mean_heaters = None if heater_power_w is None else float(heater_power_w) / n_tiles
    one = estimate(spec, mean_heaters, reads)
    power = {k: v * chips for k, v in one["power_w"].items()}
    chip_latency_s = (one["latency_ps"]["optical"] + one["latency_ps"]["electronics"]) * 1e-12
    if reprogram:
        compute_s = reads * n_tiles / spec.modulation_rate_hz
        forward_s = n_tiles * reprogram_s + compute_s + n_tiles * chip_latency_s
        ops_per_s = 2 * spec.n**2 * n_tiles / forward_s
        extra = {"duty": compute_s / forward_s, "reprogram_s": reprogram_s}
    else:
        forward_s = reads / spec.modulation_rate_hz + chip_latency_s
        ops_per_s = 2 * spec.n**2 * spec.modulation_rate_hz * n_tiles / reads
        extra = {}
    tops = ops_per_s / 1e12
    return {
        **one,
        "throughput_tops": tops,
        "power_w": power,
        "tops_per_w": tops / power["total_w"],
        "tops_per_mm2": tops / (spec.area_mm2 * chips),
        "energy_per_op_pj": power["total_w"] / ops_per_s * 1e12,
        "tiles": n_tiles,
        "chips": chips,
        "latency_per_forward_s": forward_s,
        **extra,
    }


# Digital operations, 45 nm CMOS (M. Horowitz, "Computing's energy problem (and what we can do about it)",
# ISSCC 2014): a 32-bit float multiply 3.7 pJ and add 0.9 pJ; a multiply-accumulate is both.
DIGITAL_PJ = {"fp32_mac": 3.7 + 0.9, "fp32_add": 0.9}
DIGITAL_SOURCE = "Horowitz, ISSCC 2014, 45 nm: FP32 multiply 3.7 pJ, add 0.9 pJ"
# a published digital accelerator, at its best: Google's first TPU, 92 TOPS peak (65,536 8-bit MACs at
# 700 MHz, two ops per MAC) at its measured busy power of 40 W
ACCELERATOR = {
    "name": "Google TPU v1 (28 nm, 8-bit)",
    "tops_per_w": 92.0 / 40.0,
    "source": "Jouppi et al., ISCA 2017: 92 TOPS peak, 40 W busy power (its Table 2)",
}


@dataclass(frozen=True)
class LayerLoad:
    """One affine layer of an actor, per inference.

    :param name: the layer's name (L1, L2, ..., out).
    :param macs: its multiply-accumulates per inference.
    :param outputs: its output size.
    :param vectors: input vectors per inference (T for a hidden-to-hidden layer, 1 for L1 and the output).
    :param chip: the layer's chip estimate (:func:`estimate` or :func:`tiled_estimate`), None in software.
    """

    name: str
    macs: int
    outputs: int
    vectors: int
    chip: dict[str, Any] | None = None


def actor_inference(
    layers: list[LayerLoad],
    neuron_steps: int,
    normalized_inputs: int = 0,
    encoder_ops: int = 0,
    pj: dict[str, float] = DIGITAL_PJ,
) -> dict[str, Any]:
    """The energy and chip time of one inference of a whole actor: each chip layer's power for the time
    its vectors occupy its chips (``power x reads / modulation rate`` per vector, or one forward through
    reprogrammed tiles), with the bias and per-output gain applied digitally; each software layer's MACs
    and bias; the LIF updates (a MAC and a comparison per neuron and step); the input normalization (a
    MAC and two comparisons per input); a population encoder's operations (counted as MACs).  Digital
    energies from :data:`DIGITAL_PJ`.

    :param layers: the actor's affine layers.
    :param neuron_steps: LIF neuron updates per inference (neurons x T).
    :param normalized_inputs: inputs normalized per inference (0: none).
    :param encoder_ops: a population encoder's operations per inference (0: none).
    :param pj: digital energy per operation, pJ.
    :return: ``energy_nj`` by part and in total, ``chip_time_ns``, the ops, the whole-system TOPS/W, and
        the same ops on a published digital accelerator at its peak efficiency (:data:`ACCELERATOR`).
    """
    per_layer, chip_ns = [], 0.0
    for layer in layers:
        if layer.chip is None:
            optical_j = 0.0
            digital_j = (layer.macs * pj["fp32_mac"] + layer.outputs * layer.vectors * pj["fp32_add"]) * 1e-12
        else:
            e = layer.chip
            rate = e["spec"]["modulation_rate_hz"]
            vector_s = e.get("latency_per_forward_s", e["reads"] / rate)
            optical_j = e["power_w"]["total_w"] * vector_s * layer.vectors
            digital_j = (
                layer.outputs * layer.vectors * (pj["fp32_mac"] + pj["fp32_add"]) * 1e-12
            )  # gain, bias
            chip_ns += vector_s * layer.vectors * 1e9
        per_layer.append({"layer": layer.name, "on_chip": layer.chip is not None,
                          "chip_nj": optical_j * 1e9, "digital_nj": digital_j * 1e9})  # fmt: skip
    lif_nj = neuron_steps * (pj["fp32_mac"] + pj["fp32_add"]) * 1e-3
    norm_nj = normalized_inputs * (pj["fp32_mac"] + 2 * pj["fp32_add"]) * 1e-3
    encoder_nj = encoder_ops * pj["fp32_mac"] * 1e-3
    chips = sum(p["chip_nj"] for p in per_layer)
    digital = sum(p["digital_nj"] for p in per_layer) + lif_nj + norm_nj + encoder_nj
    ops = 2 * sum(layer.macs for layer in layers)
    total_nj = chips + digital
    return {
        "kind": "estimate",
        "layers": per_layer,
        "energy_nj": {
            "chips": chips,
            "digital_layers": sum(p["digital_nj"] for p in per_layer),
            "lif": lif_nj,
            "normalization": norm_nj,
            "encoding": encoder_nj,
            "total": total_nj,
        },
        "chip_time_ns": chip_ns,
        "ops": ops,
        "tops_per_w_whole_system": ops / (total_nj * 1e-9) / 1e12 if total_nj > 0 else None,
        "digital_source": DIGITAL_SOURCE,
        "accelerator": {**ACCELERATOR, "nj_same_ops": ops / (ACCELERATOR["tops_per_w"] * 1e12) * 1e9},
    }
