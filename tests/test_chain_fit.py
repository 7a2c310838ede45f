"""The column fit of the characterization: the chain's grid tables and its exact minimum, and the
peeling they make possible on meshes where random restarts fail (N = 32)."""

import itertools
import math

import numpy as np
import pytest
import torch as th
from fakes import ShortRangeChip, TinyBackend

from sb3_photonic_snn.calibration import characterize_offsets, spgd_calibrate
from sb3_photonic_snn.calibration.chain_fit import (
    Term,
    angle_grid,
    chain_minimum,
    chain_refine,
    chain_value,
    term_table,
)
from sb3_photonic_snn.calibration.peeling import Peeling
from sb3_photonic_snn.photonics import SimulatedChip
from sb3_photonic_snn.photonics.chip import ChipConfig
from sb3_photonic_snn.photonics.mesh import Topology


def _random_term(rng, mzis, rows=5, cols=4):
    left = tuple(rng.normal(size=(rows, 2)) for _ in range(2))
    right = tuple(rng.normal(size=(cols, 2)) for _ in range(2))
    return Term(mzis, left, right, rng.normal(size=(2, 2)), rng.normal(size=(rows, cols)))


def _direct(term, angles):
    """The term's definition, summed outer products of the two modes' vectors, at given angles."""
    e = [
        np.array([1.0, 0.0]) if m is None else np.array([math.cos(a / 2), math.sin(a / 2)])
        for m, a in zip(term.mzis, angles, strict=True)
    ]
    change = sum(
        term.change[i, j] * np.outer(term.left[i] @ e[i], term.right[j] @ e[j])
        for i in range(2)
        for j in range(2)
    )
    return float(np.sum((change - term.measured) ** 2))


def mesh_errors(found, chip):
    """The table's error on each mesh MZI against the chip's hidden offsets, wrapped to (-pi, pi]."""
    error = np.mod(found.offsets - chip.offsets + math.pi, 2 * math.pi) - math.pi
    return error[: chip.topology.n_mesh_controls]


def test_term_table_is_the_term_at_every_grid_pair():
    rng = np.random.default_rng(0)
    grid = angle_grid(9)
    pair = _random_term(rng, (0, 1))
    table = term_table(pair, grid)
    assert table.shape == (9, 9)
    for a, b in [(0, 0), (3, 7), (8, 2)]:
        assert table[a, b] == pytest.approx(_direct(pair, (grid[a], grid[b])), rel=1e-10)
    edge = _random_term(rng, (None, 2))  # a mode no MZI of the column crosses: one angle only
    table = term_table(edge, grid)
    assert table.shape == (1, 9)
    assert table[0, 4] == pytest.approx(_direct(edge, (0.0, grid[4])), rel=1e-10)


def test_chain_minimum_is_the_brute_force_minimum_over_the_grid():
    rng = np.random.default_rng(1)
    grid = angle_grid(6)
    terms = [
        _random_term(rng, (None, 0)),
        _random_term(rng, (0, 1)),
        _random_term(rng, (2, 1)),
        _random_term(rng, (2, 3)),
        _random_term(rng, (3, None)),
    ]

    def total(angles):
        return sum(_direct(t, [0.0 if m is None else angles[m] for m in t.mzis]) for t in terms)

    brute = min(itertools.product(grid, repeat=4), key=total)
    found = chain_minimum(terms, 4, grid)
    assert total(found) == pytest.approx(total(brute), rel=1e-12)
    np.testing.assert_allclose(found, brute)
    assert chain_value(terms, found) == pytest.approx(total(found), rel=1e-10)  # every term summed
    with pytest.raises(ValueError, match="not neighbours"):
        chain_minimum([_random_term(rng, (0, 2))], 3, grid)


def test_chain_refine_goes_from_the_grid_minimum_to_a_stationary_point_of_the_definition():
    rng = np.random.default_rng(2)
    terms = [_random_term(rng, (None, 0)), _random_term(rng, (0, 1)), _random_term(rng, (1, 2))]

    def total(angles):
        return sum(_direct(t, [0.0 if m is None else angles[m] for m in t.mzis]) for t in terms)

    start = chain_minimum(terms, 3, angle_grid(12))
    refined = chain_refine(terms, start.astype(np.float32))  # a float32 start is refined in float64
    assert refined.dtype == np.float64 and total(refined) <= total(start)
    h = 1e-6  # the definition's own gradient there, by central differences
    gradient = [(total(refined + h * e) - total(refined - h * e)) / (2 * h) for e in np.eye(3)]
    np.testing.assert_allclose(gradient, 0.0, atol=1e-5 * max(1.0, total(refined)))
    assert chain_refine([_random_term(rng, (None, None))], start).tolist() == start.tolist()  # no angle


@pytest.mark.slow
@pytest.mark.parametrize("scheme", ["column", "each"])
def test_characterization_recovers_every_offset_of_a_32_mode_paper_chip(scheme):
    # Offsets only (no other error): the table must be the chip's hidden one, column by column.  The
    # random restarts this fit replaced got 30 of 33 columns wrong here (errors up to 2.7 rad).  By
    # default every MZI of a column turns in one setting read with all 32 Hadamard inputs (33 columns);
    # turns='each' reads each MZI's turn alone, here with all 32 inputs.  Either way the attenuators step
    # in two groups of non-neighbours (3 settings each), and the base is read twice (the noise check).
    chip = SimulatedChip("paper", 32, ChipConfig(phase_offsets=True), seed=3)
    kwargs = dict(turns="each", turn_inputs=32) if scheme == "each" else {}
    found = characterize_offsets(chip, seed=0, attempts=1, **kwargs)
    assert np.abs(mesh_errors(found, chip)).max() < 1e-4
    assert found.residual < 1e-8
    turns = 33 * 32 if scheme == "column" else (32 * 33 // 2) * 32
    assert found.n_measurements == (2 * 3 + 2) * 32 + turns


@pytest.mark.heavy
def test_svd_turns_read_through_a_subset_of_hadamard_inputs_give_every_mesh_offset():
    # U mesh: M_k X^T = (P B_k P^T) M1 X^T, seen through M1 X^T; V mesh: M1^-1 M_k X^T, through X
    n, per_turn = 10, 8
    chip = SimulatedChip("svd", n, ChipConfig(phase_offsets=True), seed=2)
    found = characterize_offsets(
        chip, seed=0, attempts=1, probe="hadamard", turns="each", turn_inputs=per_turn
    )
    assert np.abs(mesh_errors(found, chip)).max() < 1e-4
    hadamard = 16  # 2^ceil(log2 10) inputs per whole reading: attenuators, the base (twice), the second base
    assert found.n_measurements == (n * 3 + 3) * hadamard + 2 * (n * (n - 1) // 2) * per_turn


@pytest.mark.heavy
def test_averaged_readings_sharpen_the_table_of_a_noisy_svd_chip():
    # read noise 0.01 of full scale: one reading's signal-to-noise ratio is about 8 at N = 8; averaging
    # 16 readouts into each reading cuts the noise std 4 times, and so the table's errors
    n = 8
    errors, counts = {}, {}
    for reads in (1, 16):
        chip = SimulatedChip("svd", n, ChipConfig(phase_offsets=True, detector_noise=0.01), seed=2)
        found = characterize_offsets(chip, seed=0, attempts=1, probe="hadamard", reads=reads)
        errors[reads] = np.sqrt(np.mean(mesh_errors(found, chip) ** 2))
        counts[reads] = found.n_measurements
    # one turn per MZI of the 2 meshes (svd's default); the base is read twice with a single readout (the
    # noise check), 16 times with 16
    assert counts[16] == 16 * (counts[1] - n) == 16 * ((n * 3 + 2) * n + 2 * (n * (n - 1) // 2) * n)
    assert errors[16] < errors[1] / 2.5
    for bad in (0, True):  # a bool is no count of readouts
        with pytest.raises(ValueError, match="reads must be"):
            characterize_offsets(chip, reads=bad)
    with pytest.raises(ValueError, match="characterize_reads must be"):
        spgd_calibrate(chip, np.eye(n), init="model", offsets="characterize", characterize_reads=1.5)


def test_turn_inputs_are_refused_where_they_cannot_apply():
    paper = SimulatedChip("paper", 20, ChipConfig(phase_offsets=True), seed=0)
    with pytest.raises(ValueError, match=r"^turn_inputs < N needs the Hadamard probe$"):
        characterize_offsets(paper, probe="basis", turn_inputs=8)
    with pytest.raises(ValueError, match="turn_inputs must be"):
        characterize_offsets(paper, turn_inputs=1)
    with pytest.raises(ValueError, match="turn_inputs must be"):
        spgd_calibrate(paper, np.eye(20), init="model", offsets="characterize", turn_inputs=1.5)


@pytest.mark.heavy
@pytest.mark.parametrize("n", [7, 10])  # odd N: the two columns beside the attenuators have one parity
def test_characterization_recovers_every_mesh_offset_of_an_svd_chip(n):
    # Both meshes are peeled by the chain fit: V from its inputs, U from its outputs (transposed rows); the
    # two columns beside the attenuators come from a joint fit to two bases (one with every other
    # attenuator at half transmission: with all equal, odd N shows only the sum of those two angles).
    chip = SimulatedChip("svd", n, ChipConfig(phase_offsets=True), seed=2)
    found = characterize_offsets(chip, seed=0, attempts=1)
    assert np.abs(mesh_errors(found, chip)).max() < 1e-4
    # the svd's attenuators step one at a time (3 each), the base (twice) and the second base, and by
    # default one turn per MZI of each mesh
    assert found.n_measurements == (n * 3 + 3 + 2 * n * (n - 1) // 2) * n


@pytest.mark.parametrize("n", [4, 5])
def test_the_last_columns_start_is_the_grid_point_that_fits_its_rows(n):
    """The paper chip's last column and attenuators are fitted from a grid start: rows made from
    angles on the grid (and attenuators in (0, pi)) are reproduced exactly by the start: it is the
    least-squares choice over the grid, per MZI."""
    peel = Peeling(Topology.build("paper", n), np.random.default_rng(0))
    last = len(peel.cols) - 1
    rng = np.random.default_rng(n)
    before = np.linalg.qr(rng.normal(size=(peel.modes, peel.modes)))[0]  # the columns before: orthogonal
    grid = angle_grid()
    angles = grid[rng.integers(len(grid), size=peel.cols[last][1] - peel.cols[last][0])]
    att = rng.uniform(0.3, 2.8, size=n)

    def rows(angles, att):
        column = peel._column(last, th.as_tensor(angles)).numpy()
        return np.cos(att / 2)[:, None] * (column @ before)[:n, :n]

    seen = rows(angles, att)
    start = peel._last_start(last, before, seen)
    np.testing.assert_allclose(rows(*start), seen, atol=1e-9)


def test_characterization_reports_each_stage_with_the_measurements_spent_so_far():
    """Paper chip, N = 3, unit inputs (3 measurements a reading): the attenuators step in two groups of
    non-neighbours (3 readings each), then the base (twice) and one setting per mesh column (4 columns); the
    fits measure nothing."""
    n = 3
    seen = []
    found = characterize_offsets(
        SimulatedChip("paper", n, "typical", seed=0), attempts=2, progress=lambda *a: seen.append(a)
    )
    after_sweeps = (2 * 3 + 2 + (n + 1)) * n
    assert seen == [
        ("attenuators", 2 * 3 * n),
        ("sweeps", after_sweeps),
        ("fit 1", after_sweeps),
        ("fit 2", after_sweeps),
    ]
    assert found.n_measurements == after_sweeps


def test_characterization_refuses_a_chip_it_cannot_model_before_measuring():
    with pytest.raises(ValueError, match=r"^characterization needs the chip's topology and phase law$"):
        characterize_offsets(TinyBackend())
    chip = SimulatedChip("paper", 4, "typical", seed=0)
    svd = Topology.build("svd", 4)
    with pytest.raises(
        ValueError, match=rf"topology has {svd.n_controls} controls, backend has {chip.n_controls}"
    ):
        characterize_offsets(chip, topology=svd)
    with pytest.raises(ValueError, match=r"^characterization needs every shifter to span 4 pi of phase$"):
        characterize_offsets(ShortRangeChip("paper", 4, "typical", seed=0))
    with pytest.raises(ValueError, match=r"reads must be an int >= 1, got 0"):
        characterize_offsets(chip, reads=0)
