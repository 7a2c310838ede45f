"""The characterization's readings: a mesh column turned in one setting, the attenuators stepped in groups,
and the refusal of a chip too noisy to characterize."""

import math
import re

import numpy as np
import pytest
from test_chain_fit import mesh_errors

from sb3_photonic_snn.calibration import NoisyChipError, characterize_offsets, spgd_calibrate
from sb3_photonic_snn.calibration.offset_readings import (
    SWEEP,
    check_read_snr,
    neighbour_groups,
    resolve_turns,
    turn_groups,
)
from sb3_photonic_snn.photonics import SimulatedChip
from sb3_photonic_snn.photonics.chip import ChipConfig
from sb3_photonic_snn.photonics.mesh import Topology


@pytest.mark.parametrize("topology", ["paper", "svd"])
def test_a_turned_column_reads_the_sum_of_its_single_turns(topology):
    # The MZIs of a column act on disjoint mode pairs: (B_1 - I)(B_2 - I) = 0, so the column turned at
    # once changes the chip by exactly the sum of what each turn alone changes
    chip = SimulatedChip(topology, 6, ChipConfig(phase_offsets=True, split_error_std=0.03), seed=1)
    drive = np.random.default_rng(0).uniform(0, 4 * math.pi, chip.n_controls)
    law = chip.phase_law

    def matrix(phases):
        chip.set_voltages(law.voltage(phases))
        return chip.measure(np.eye(6)).T

    base = matrix(drive)
    a, b = chip.topology.meshes[0].column_slices[1]
    column = drive.copy()
    column[a:b] += SWEEP
    singles = []
    for k in range(a, b):
        one = drive.copy()
        one[k] += SWEEP
        singles.append(matrix(one) - base)
    np.testing.assert_allclose(matrix(column) - base, sum(singles), atol=1e-12)


def test_neighbours_are_never_stepped_together():
    chain = np.eye(6, k=1) + np.eye(6, k=-1)  # heater i beside i - 1 and i + 1
    assert neighbour_groups(range(6), chain) == [[0, 2, 4], [1, 3, 5]]
    assert neighbour_groups([0, 1, 2], np.zeros((3, 3))) == [[0, 1, 2]]
    topo = Topology.build("paper", 5)  # no two MZIs of a column are layout neighbours: a group per column
    groups = turn_groups(topo, "column")[0]
    assert [len(g) for g in groups] == [b - a for a, b in topo.meshes[0].column_slices]
    assert turn_groups(topo, "each")[0] == [[k] for k in range(topo.meshes[0].n_mzis)]


@pytest.mark.parametrize(("topology", "n"), [("paper", 8), ("paper", 7), ("svd", 7)])
def test_column_turns_recover_every_mesh_offset(topology, n):
    # offsets only: the table is the chip's hidden one; paper reads 2 x 3 attenuator settings, the base
    # (twice: the noise check), one setting per column (n + 1); svd 3 per attenuator, the two bases (the
    # first twice) and n columns per mesh
    chip = SimulatedChip(topology, n, ChipConfig(phase_offsets=True), seed=3)
    found = characterize_offsets(chip, seed=0, attempts=1, turns="column")
    assert np.abs(mesh_errors(found, chip)).max() < 1e-4
    settings = 2 * 3 + 2 + n + 1 if topology == "paper" else n * 3 + 3 + 2 * n
    assert found.n_measurements == settings * n


def test_a_chip_too_noisy_to_characterize_is_refused_before_its_turns():
    # read noise 0.05 of full scale at N = 8: one reading's ratio is about 2 (under the refusal's 4)
    chip = SimulatedChip("paper", 8, ChipConfig(phase_offsets=True, detector_noise=0.05), seed=3)
    with pytest.raises(NoisyChipError) as refused:
        characterize_offsets(chip, seed=0)
    assert chip.n_measurements == (2 * 3 + 2) * 8  # the attenuators and the base: no turn was measured
    named = re.search(r"ratio on this chip is ([\d.]+) .*characterize_reads=(\d+) ", str(refused.value))
    snr, need = float(named[1]), int(named[2])
    assert 1.0 < snr < 4.0 and need == math.ceil((4.0 / snr) ** 2)
    averaged = characterize_offsets(chip, seed=0, reads=need)  # as the message says: it runs
    assert averaged.read_snr == pytest.approx(snr, rel=0.3)
    characterize_offsets(chip, seed=0, min_read_snr=0)  # told to run anyway
    with pytest.raises(NoisyChipError):
        spgd_calibrate(chip, np.eye(8), init="model", offsets="characterize")


def test_the_refusal_threshold_applies_to_the_averaged_reading():
    check_read_snr(None, 1, 4.0)  # a single read has no spread: nothing to judge
    check_read_snr(2.0, 4, 4.0)  # 2 x sqrt(4) = 4: enough
    check_read_snr(1.0, 1, 0.0)  # 0: never
    with pytest.raises(NoisyChipError, match=r"characterize_reads=16 "):
        check_read_snr(1.0, 1, 4.0)
    with pytest.raises(ValueError, match="min_read_snr must be"):
        spgd_calibrate(
            SimulatedChip("paper", 4), np.eye(4), init="model", offsets="characterize", min_read_snr=-1
        )


def test_turn_schemes_are_checked():
    assert resolve_turns("auto", None, "paper") == "column" and resolve_turns("auto", 16, "paper") == "each"
    assert resolve_turns("auto", None, "svd") == "each"  # one turn per MZI measured better on lossy svd chips
    with pytest.raises(ValueError, match=r"turns must be one of \('auto', 'each', 'column'\), got 'all'"):
        resolve_turns("all")
    with pytest.raises(ValueError, match="turn_inputs reads single turns: it needs turns='each'"):
        characterize_offsets(SimulatedChip("paper", 20), turns="column", turn_inputs=8)
