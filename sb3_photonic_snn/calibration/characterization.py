"""In-situ characterization of a chip's phase offsets, through the backend protocol only.

A model start (``spgd_calibrate(init='model')``) needs each shifter's phase offset: with offsets uniform in
[0, 2 pi) the ideal-model voltages land on a random-looking matrix.  This finds a table of offsets from
measurements alone (``set_voltages`` + ``measure``), using the chip's design (topology) and datasheet
phase law:

1. the attenuators, three drive steps each, give their offsets and the gain, and are then set to full
   transmission so that the base matrix ``M1`` is well conditioned;
2. the base is read twice: one reading's signal-to-noise ratio, and the refusal of a chip too noisy to
   characterize (``min_read_snr``) before anything costly is measured;
3. quarter turns of the mesh MZIs: a whole column at once by default, or each MZI alone
   (``offset_readings.py``, which also steps the attenuators);
4. the fits: the angles peeled column by column from the turns, ``attempts`` times on the same
   readings, the table that best explains ``M1`` kept (``peeling.py``).

Cost on the paper topology, by default: ``2 x 3`` attenuator settings (two groups of non-neighbours),
the base twice, one setting per mesh column (N + 1), each of N inputs: ``(N + 9) N`` measurements, 17,536
at N = 128 (313,472 with one 32-input turn per MZI).  svd: ``3N + 3 + 2N`` settings.  No RL imports.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch as th

from sb3_photonic_snn.calibration.meter import Coordinates, Meter, auto_probe, probe_set, read_snr
from sb3_photonic_snn.calibration.offset_readings import (
    MIN_READ_SNR,
    attenuator_gains,
    check_read_snr,
    quarter_turns,
    resolve_turns,
    turn_groups,
)
from sb3_photonic_snn.calibration.peeling import ATTEMPTS, Peeling, split_shift
from sb3_photonic_snn.photonics.backend import PhotonicBackend
from sb3_photonic_snn.photonics.chip import PhaseLaw
from sb3_photonic_snn.photonics.counts import is_count
from sb3_photonic_snn.photonics.mesh import Topology
from sb3_photonic_snn.photonics.programming import cosine_similarity

TURN_INPUTS = 16  # the fewest Hadamard inputs that read a quarter turn by default; N/4 past N = 64


@dataclass
class Characterization:
    """A phase-offset table (rad per control, ``phase = drive + offset``) and what it cost.

    :param offsets: the table.
    :param n_measurements: what the characterization measured.
    :param residual: ``1 - cos`` between the model with this table and the chip at the base setting.
    :param candidates: every attempt's table, best first.
    :param read_snr: one reading's signal-to-noise ratio at the base setting (from its repeated reads).
    """

    offsets: np.ndarray
    n_measurements: int
    residual: float  # 1 - cos between the model with this table and the chip, at the base setting
    read_snr: float | None = None  # one reading's signal-to-noise ratio at the base setting
    candidates: list[np.ndarray] = field(default_factory=list)  # every attempt's table, best first


def characterize_offsets(
    backend: PhotonicBackend,
    topology: Topology | None = None,
    phase_law: PhaseLaw | None = None,
    seed: int = 0,
    progress: Callable[[str, int], object] | None = None,
    attempts: int = ATTEMPTS,
    probe: str = "auto",
    turn_inputs: int | None = None,
    reads: int = 1,
    turns: str = "auto",
    min_read_snr: float = MIN_READ_SNR,
) -> Characterization:
    """Measure a phase-offset table of a chip of either topology (see the module docstring).

    ``topology`` and ``phase_law`` default to the backend's own attributes; ``progress(stage, n_measured)``
    is called as each of the ``2 + attempts`` stages finishes ('attenuators', 'sweeps', 'fit 1', ...).
    The fits run ``attempts`` times on the same measurements (no extra cost on the chip) and the table
    that best reproduces the base matrix is kept.

    :param backend: the chip.
    :param topology: its mesh design (default: ``backend.topology``).
    :param phase_law: its voltage-to-phase law (default: ``backend.phase_law``).
    :param seed: the seed of the base setting and of the fits' restarts.
    :param progress: called as ``progress(stage, measurements)`` after each stage.
    :param attempts: fits of the same measurements.
    :param probe: the inputs of each reading: ``"basis"``, ``"hadamard"`` (+-1 inputs, N times less noise
        variance), or ``"auto"``: hadamard past 16 inputs.  (A ``"data"`` probe of a calibration reads
        the matrix here from the unit inputs.)
    :param turn_inputs: with the Hadamard probe: how many of its input vectors read each MZI's quarter
        turn (a random subset of its rows, the same for every turn); None: ``max(16, N / 4)``
        (measured on typical paper chips: 16 at N = 64 reach 0.997 of the ceiling as every input does;
        at N = 128, 16 reach 0.960 and 32 0.981); N or more: all.  A turn changes the mesh by a rank-2
        term whose column fit has two unknown angles, so a few inputs pin it, and the turns are most of
        the cost (one reading per MZI).  The unit inputs read every input.
    :param turns: ``"column"`` (every MZI of a mesh column turned in one setting, read with every input),
        ``"each"`` (one setting per MZI, the earlier scheme; ``turn_inputs`` applies to it) or ``"auto"``
        (``"each"`` where ``turn_inputs`` is given or on svd, else ``"column"``); see ``offset_readings.py``.
    :param min_read_snr: the refusal: the base setting is read twice (or ``reads`` times), and where one
        reading's signal-to-noise ratio times ``sqrt(reads)`` is under this, :class:`NoisyChipError`
        is raised before the turns are measured (0: never).
    :param reads: readouts averaged into every reading (each costs ``reads`` times the measurements).
        A reading's noise is a fixed fraction of the full scale while the signal falls with the path's
        loss, so a long lossy mesh needs it: on a typical svd chip at N = 128 (257 MZIs, 25.7 dB) one
        reading's signal-to-noise ratio is about 1.4 (``CalibrationResult.read_snr``).
    """
    if not is_count(reads):
        raise ValueError(f"reads must be an int >= 1, got {reads!r}")
    topology, phase_law = _models(backend, topology, phase_law)
    probe = auto_probe("basis" if probe == "data" else probe, backend.n_inputs)
    meter = Meter(backend, inputs=probe_set(probe, backend.n_inputs))
    coords = Coordinates(backend, phase_law, 0.0)
    if not coords.periodic:
        raise ValueError("characterization needs every shifter to span 4 pi of phase")
    scheme = resolve_turns(turns, turn_inputs, topology.name)
    per_turn = _turn_count(meter, topology, turn_inputs) if scheme == "each" else None

    def read(drive: np.ndarray) -> np.ndarray:
        return meter.as_matrix(meter.repeated(coords.wrapped_voltages(drive), reads)[0])

    rng = np.random.default_rng(seed)
    drive = rng.uniform(0, 4 * math.pi, topology.n_controls) + coords.lo
    gains = attenuator_gains(read, topology, drive)
    if progress is not None:
        progress("attenuators", meter.count)
    readings, spread = meter.repeated(coords.wrapped_voltages(drive), max(reads, 2))
    base, snr = meter.as_matrix(readings), read_snr(readings, spread)
    check_read_snr(snr, reads, min_read_snr)
    turn_probe, read_turn = None, read
    if per_turn is not None:  # a random subset: rows of a Sylvester matrix taken in order repeat columns
        turn_probe = meter.inputs[np.sort(rng.choice(meter.inputs.shape[0], per_turn, replace=False))]

        def read_turn(drive: np.ndarray) -> np.ndarray:  # M X^T: the subset's readings (outputs, inputs)
            return meter.repeated(coords.wrapped_voltages(drive), reads, turn_probe)[0].T

    split = _split_base(read, topology, drive)
    groups = turn_groups(topology, scheme)
    sweeps = quarter_turns(read_turn, topology, drive, base, groups, whole=turn_probe is None)
    if progress is not None:
        progress("sweeps", meter.count)
    fitter = Peeling(topology, rng, turn_probe, groups[0])
    found = []
    for attempt in range(attempts):  # the fits differ per attempt: rank tables by how well they explain M1
        fitter.attempt = attempt
        if split is not None:  # svd
            phases = fitter.peel_svd(*sweeps, base, float(np.mean(gains)), split)
        else:
            phases = fitter.peel_paper(sweeps[0], base)
        found.append((_residual(topology, phases, base), phases - drive))
        if progress is not None:
            progress(f"fit {attempt + 1}", meter.count)
    found.sort(key=lambda f: f[0])
    return Characterization(
        offsets=found[0][1],
        n_measurements=meter.count,
        residual=found[0][0],
        candidates=[f[1] for f in found],
        read_snr=snr,
    )


def _turn_count(meter: Meter, topology: Topology, turn_inputs: int | None) -> int | None:
    """How many of the meter's Hadamard inputs read each quarter turn (default ``max(TURN_INPUTS, N/4)``);
    None: the whole probe (the unit inputs, or ``turn_inputs`` >= N).  Checked before anything is
    measured."""
    n = meter.inputs.shape[0]
    if turn_inputs is not None and not (isinstance(turn_inputs, int) and turn_inputs >= 2):
        raise ValueError(f"turn_inputs must be None or an int >= 2, got {turn_inputs!r}")
    if meter.basis:
        if turn_inputs is not None and turn_inputs < n:
            raise ValueError("turn_inputs < N needs the Hadamard probe")
        return None
    k = max(TURN_INPUTS, meter.backend.n_inputs // 4) if turn_inputs is None else turn_inputs
    return None if k >= n else k


def _models(
    backend: PhotonicBackend, topology: Topology | None, phase_law: PhaseLaw | None
) -> tuple[Topology, PhaseLaw]:
    """The topology and phase law the characterization works with: those given, else the backend's;
    refused where either is missing or the topology's controls are not the backend's."""
    topology = topology if topology is not None else getattr(backend, "topology", None)
    phase_law = phase_law if phase_law is not None else getattr(backend, "phase_law", None)
    if not isinstance(topology, Topology) or phase_law is None:
        raise ValueError("characterization needs the chip's topology and phase law")
    if topology.n_controls != backend.n_controls:
        raise ValueError(f"topology has {topology.n_controls} controls, backend has {backend.n_controls}")
    return topology, phase_law


def _split_base(
    read: Callable[[np.ndarray], np.ndarray], topology: Topology, drive: np.ndarray
) -> np.ndarray | None:
    """svd: a second base reading with every other attenuator at half transmission (None on paper).
    With all of them equal, the 2x2 blocks of the two columns beside them (same parity for odd N) show
    only the sum of the two angles; unequal transmissions pin each, for one more setting."""
    if topology.name != "svd":
        return None
    split = drive.copy()
    split[topology.n_mesh_controls :] += split_shift(topology.n)
    return read(split)


def _residual(topology: Topology, phases: np.ndarray, base: np.ndarray) -> float:
    """How badly the ideal model at ``phases`` explains the base reading: one minus the absolute cosine."""
    with th.no_grad():
        model = topology.ideal_matrix(th.as_tensor(phases)).numpy()
    return 1.0 - abs(cosine_similarity(model, base))
