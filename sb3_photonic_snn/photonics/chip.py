"""A simulated MZI chip behind the backend protocol (:mod:`sb3_photonic_snn.photonics.backend`), with
the non-idealities a real one has, its presets and its phase law."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch as th

from sb3_photonic_snn.photonics.mesh import CROSSING, Topology, couplers, mzi_from_couplers, rotation_blocks

PRESETS = ("ideal", "typical", "paper")
PHASE_LAWS = ("power", "linear")


@dataclass(frozen=True)
class PhaseLaw:
    """Nominal drive law of a thermo-optic shifter: ``phase = pi (V/V_pi)^2`` (power) or ``pi V/V_pi``.

    :param kind: ``"power"`` or ``"linear"``.
    :param v_pi: the voltage of a pi phase shift.
    """

    kind: str = "power"
    v_pi: float = 4.36

    def __post_init__(self) -> None:
        if self.kind not in PHASE_LAWS:
            raise ValueError(f"unknown phase law {self.kind!r}; choose one of {PHASE_LAWS}")
        if not self.v_pi > 0:
            raise ValueError(f"v_pi must be > 0, got {self.v_pi}")

    def phase(self, v: np.ndarray | th.Tensor) -> Any:
        r = v / self.v_pi
        return math.pi * (r * r if self.kind == "power" else r)

    def voltage(self, phase: np.ndarray) -> np.ndarray:
        """Smallest non-negative voltage whose drive phase equals ``phase`` (which must be >= 0)."""
        phase = np.asarray(phase, dtype=np.float64)
        if np.any(phase < 0):
            raise ValueError("drive phases must be >= 0")
        r = phase / math.pi
        return self.v_pi * (np.sqrt(r) if self.kind == "power" else r)

    def voltage_for(self, phase: np.ndarray, offset: np.ndarray | float = 0.0) -> np.ndarray:
        """Voltage that puts a shifter with this offset at ``phase`` (modulo 4 pi, one MZI turn)."""
        return self.voltage(np.mod(np.asarray(phase) - offset, 4 * math.pi))


@dataclass(frozen=True)
class ChipConfig:
    """Every non-ideality of the simulated chip, each switched off by its zero/None value.

    Figures of the ``typical`` preset come from the literature summarized in ``docs/design.md``.

    :param phase_law: ``"power"`` (thermo-optic, ``pi (V/V_pi)^2``) or ``"linear"``.
    :param v_pi: the voltage of a pi shift.
    :param v_max: the top of every control's range (it must give 4 pi of phase).
    :param p_pi_mw: a heater's power at ``v_pi``, mW.
    :param phase_offsets: fabrication offsets, uniform in [0, 2 pi).
    :param split_error_std: coupler angle error, rad off pi/4.
    :param loss_db_per_mzi: insertion loss per MZI, dB.
    :param crosstalk: the fraction of a heater's phase its neighbours see.
    :param dac_bits: DAC resolution (None: exact voltages).
    :param detector_noise: read-noise std, fraction of full scale.
    :param adc_bits: ADC resolution (None: exact readings).
    :param drift_std: random walk of the offsets, rad per measured input vector.
    """

    phase_law: str = "power"
    v_pi: float = 4.36
    v_max: float = 10.8
    p_pi_mw: float = 25.0
    phase_offsets: bool = False  # fabrication offsets, uniform in [0, 2 pi)
    split_error_std: float = 0.0  # coupler angle error (rad off pi/4); 0.03 ~ 3 % split-ratio error
    loss_db_per_mzi: float = 0.0
    crosstalk: float = 0.0  # fraction of a heater's phase seen by each neighbouring heater
    dac_bits: int | None = None
    detector_noise: float = 0.0  # read noise std, fraction of full scale
    adc_bits: int | None = None
    drift_std: float = 0.0  # random walk of the offsets, rad per measured input vector

    def __post_init__(self) -> None:
        PhaseLaw(self.phase_law, self.v_pi)
        if not self.v_max > 0:
            raise ValueError(f"v_max must be > 0, got {self.v_max}")
        if self.phase_span < 4 * math.pi:
            raise ValueError(
                f"v_max={self.v_max} V gives a phase span of {self.phase_span / math.pi:.2f} pi; an MZI "
                "needs 4 pi (a full turn of its rotation angle theta/2), so raise v_max"
            )
        for name in ("split_error_std", "loss_db_per_mzi", "crosstalk", "detector_noise", "drift_std"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        for name in ("dac_bits", "adc_bits"):
            bits = getattr(self, name)
            if bits is not None and not (isinstance(bits, int) and 2 <= bits <= 32):
                raise ValueError(f"{name} must be None or an int in 2..32, got {bits!r}")

    @property
    def law(self) -> PhaseLaw:
        return PhaseLaw(self.phase_law, self.v_pi)

    @property
    def phase_span(self) -> float:
        return float(PhaseLaw(self.phase_law, self.v_pi).phase(self.v_max))

    @staticmethod
    def preset(name: str) -> ChipConfig:
        """``ideal`` (no effects), ``typical`` (literature figures) or ``paper`` (the paper's chip)."""
        if name == "ideal":
            return ChipConfig()
        typical = ChipConfig(
            phase_offsets=True,
            split_error_std=0.03,
            loss_db_per_mzi=0.1,
            crosstalk=0.01,
            dac_bits=16,
            detector_noise=0.002,
            adc_bits=12,
            drift_std=1e-5,
        )
        if name == "typical":
            return typical
        if name == "paper":
            # 16x16 thermo-optic TiN chip on a TEC at 25 C: typical figures, drift held off by the TEC.
            # P_pi from the paper's energy figures: 1.8 W in all, of which the laser, modulators,
            # detectors and converters take 1.19 W (energy.EnergySpec), leaves 0.61 W for 152 heaters,
            # 4.0 mW each on average; programmed at the cheapest equivalent setting a heater draws about
            # P_pi on average (heater_power.py), so P_pi = 4 mW (thermally isolated TiN heaters reach 1-3).
            return dataclasses.replace(typical, drift_std=0.0, p_pi_mw=4.0)
        raise ValueError(f"unknown chip preset {name!r}; choose one of {PRESETS}")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @staticmethod
    def from_dict(data: dict[str, Any]) -> ChipConfig:
        known = {f.name for f in dataclasses.fields(ChipConfig)}
        unknown = set(data) - known
        if unknown:
            raise ValueError(f"unknown ChipConfig fields: {sorted(unknown)}")
        return ChipConfig(**data)


def _as_batch(x: np.ndarray | th.Tensor, n: int) -> th.Tensor:
    t = th.as_tensor(x, dtype=th.float64)
    if t.ndim == 1:
        t = t[None]
    if t.ndim != 2 or t.shape[1] != n:
        raise ValueError(f"measure expects inputs of shape (batch, {n}), got {tuple(th.as_tensor(x).shape)}")
    if not th.isfinite(t).all():
        raise ValueError("measure got non-finite inputs")
    return t


class SimulatedChip:
    """An N x N MZI-mesh chip with the non-idealities of a :class:`ChipConfig`.

    The same ``seed`` gives the same chip (offsets, coupler errors) and the same noise sequence.
    Readout is the in-phase (real) part of the output field, plus detector noise and ADC quantization.

    :param topology: ``"paper"`` or ``"svd"``.
    :param n: the matrix size N.
    :param config: a preset name (``"ideal"``, ``"typical"``, ``"paper"``) or a :class:`ChipConfig`.
    :param seed: fixes the fabrication draws (offsets, coupler errors) and the noise sequence.
    """

    def __init__(
        self, topology: str = "paper", n: int = 16, config: ChipConfig | str = "typical", seed: int = 0
    ) -> None:
        self.topology = Topology.build(topology, n)
        self.preset = config if isinstance(config, str) else "custom"
        self.config = ChipConfig.preset(config) if isinstance(config, str) else config
        self.seed = int(seed)
        cfg, nc = self.config, self.topology.n_controls
        rng = np.random.default_rng(self.seed)
        self._offsets0 = rng.uniform(0, 2 * math.pi, nc) if cfg.phase_offsets else np.zeros(nc)
        self._eps = rng.normal(0.0, cfg.split_error_std, (2, nc)) if cfg.split_error_std else None
        self._couplers = None
        if self._eps is not None:  # fixed at fabrication: build the coupler matrices once
            eps_in, eps_out = (th.as_tensor(e) for e in self._eps)
            self._couplers = (couplers(eps_in), CROSSING @ couplers(eps_out))
        # crosstalk as a sparse list of (heater, neighbour) pairs: a dense matmul costs O(controls^2)
        pairs = np.nonzero(self.topology.neighbour_matrix())
        self._neighbours = tuple(th.as_tensor(p) for p in pairs) if cfg.crosstalk else None
        self._amp_loss = 10 ** (-cfg.loss_db_per_mzi / 20)
        self._noise = np.random.default_rng(self.seed + 1)
        self._drift_rng = np.random.default_rng(self.seed + 2)
        self.offsets = self._offsets0.copy()
        self.n_measurements = 0
        self._v = np.zeros(nc)
        self._matrix: th.Tensor | None = None

    # --- protocol ---------------------------------------------------------------------------------------

    @property
    def n_inputs(self) -> int:
        return self.topology.n

    @property
    def n_outputs(self) -> int:
        return self.topology.n

    @property
    def n_controls(self) -> int:
        return self.topology.n_controls

    @property
    def phase_law(self) -> PhaseLaw:
        """Nominal (datasheet) drive law; optional protocol extension that calibration uses if present."""
        return self.config.law

    @property
    def voltage_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        nc = self.n_controls
        return np.zeros(nc), np.full(nc, self.config.v_max)

    def set_voltages(self, v: np.ndarray) -> None:
        v = np.asarray(v, dtype=np.float64)
        if v.shape != (self.n_controls,):
            raise ValueError(f"expected {self.n_controls} voltages, got shape {v.shape}")
        if not np.all(np.isfinite(v)):
            raise ValueError("voltages must be finite")
        lo, hi = self.voltage_bounds
        bad = np.flatnonzero((v < lo) | (v > hi))
        if bad.size:
            i = int(bad[0])
            raise ValueError(
                f"{bad.size} voltage(s) outside [{lo[i]}, {hi[i]}] V, e.g. control {i} = {v[i]:.4g} V; "
                "voltages are never clamped"
            )
        self._v = v.copy()
        self._matrix = None

    def get_voltages(self) -> np.ndarray:
        return self._v.copy()

    def measure(self, x: np.ndarray | th.Tensor) -> np.ndarray:
        xb = _as_batch(x, self.n_inputs)
        self._advance_drift(xb.shape[0])
        m = self.field_matrix()
        y = xb @ (m.real if m.is_complex() else m).T
        cfg = self.config
        full_scale = math.sqrt(self.n_inputs) * float(xb.abs().max().clamp_min(1e-12))
        if cfg.detector_noise:
            y = y + th.from_numpy(self._noise.standard_normal(tuple(y.shape))) * (
                cfg.detector_noise * full_scale
            )
        if cfg.adc_bits:
            step = 2 * full_scale / (2**cfg.adc_bits - 1)
            y = (y / step).round().clamp(-(2 ** (cfg.adc_bits - 1)), 2 ** (cfg.adc_bits - 1)) * step
        self.n_measurements += xb.shape[0]
        return y.numpy()

    # --- physics ----------------------------------------------------------------------------------------

    def applied_voltages(self) -> np.ndarray:
        """The voltages after DAC quantization: what the heaters really see."""
        bits = self.config.dac_bits
        if not bits:
            return self._v
        step = self.config.v_max / (2**bits - 1)
        return np.round(self._v / step) * step

    def phases(self) -> th.Tensor:
        """Total phase of each shifter: offset + crosstalk-coupled drive phase."""
        drive = th.as_tensor(self.config.law.phase(self.applied_voltages()), dtype=th.float64)
        if self._neighbours is not None:
            heater, neighbour = self._neighbours
            drive = drive.index_add(0, heater, drive[neighbour], alpha=self.config.crosstalk)
        return drive + th.as_tensor(self.offsets)

    def field_matrix(self) -> th.Tensor:
        """The N x N field transfer (complex when couplers are imperfect, else real), cached per setting."""
        if self._matrix is None:
            self._matrix = self._build(self.phases())
        return self._matrix

    def _build(self, phases: th.Tensor) -> th.Tensor:
        topo = self.topology
        mesh_phases, atten_phases = topo.split(phases)
        if self._couplers is None:
            blocks = [rotation_blocks(p) for p in mesh_phases]
            atten = th.cos(atten_phases / 2)
        else:
            every = mzi_from_couplers(phases, *self._couplers)
            blocks, atten_blocks = topo.split(every.movedim(0, -1))
            blocks = [b.movedim(-1, 0) for b in blocks]
            atten = atten_blocks[0, 0]
        if self._amp_loss != 1.0:
            blocks = [b * self._amp_loss for b in blocks]
            atten = atten * self._amp_loss
        return topo.compose(blocks, atten)

    def _advance_drift(self, n_vectors: int) -> None:
        if self.config.drift_std:
            step = self.config.drift_std * math.sqrt(n_vectors)
            self.offsets = self.offsets + self._drift_rng.normal(0.0, step, self.n_controls)
            self._matrix = None

    def heater_powers_w(self) -> np.ndarray:
        """Electrical power of each heater at the present voltages (P = V^2 / R, R from P_pi at V_pi)."""
        r_ohm = self.config.v_pi**2 / (self.config.p_pi_mw * 1e-3)
        return self.applied_voltages() ** 2 / r_ohm

    def heater_power_w(self) -> float:
        """Electrical power in all heaters at the present voltages."""
        return float(np.sum(self.heater_powers_w()))

    def describe(self) -> dict[str, Any]:
        """JSON-ready description, enough to rebuild the same chip in its present (drifted) state."""
        return {
            "backend": "SimulatedChip",
            "topology": self.topology.name,
            "n": self.topology.n,
            "preset": self.preset,
            "seed": self.seed,
            "config": self.config.to_dict(),
            "offsets": self.offsets.tolist(),  # the present (drifted) fabrication offsets
        }

    @staticmethod
    def from_description(desc: dict[str, Any]) -> SimulatedChip:
        chip = SimulatedChip(
            desc["topology"], int(desc["n"]), ChipConfig.from_dict(desc["config"]), int(desc["seed"])
        )
        chip.preset = str(desc.get("preset", "custom"))
        if "offsets" in desc:
            offsets = np.asarray(desc["offsets"], dtype=np.float64)
            if offsets.shape != chip.offsets.shape or not np.all(np.isfinite(offsets)):
                raise ValueError(f"chip description has {offsets.size} offsets, expected {chip.n_controls}")
            chip.offsets = offsets
        return chip

    def __repr__(self) -> str:
        topo = self.topology
        return f"SimulatedChip({topo.name!r}, n={topo.n}, preset={self.preset!r}, seed={self.seed})"
