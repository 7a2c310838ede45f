"""A layer of any shape on tiles of N x N chips: the tiled backend computes the block matrix assembled
by hand, its calibration is each tile's own, and the tiled layer goes wherever one chip goes (map_to_chip,
live mode, save and load, the energy table)."""

from __future__ import annotations

import math
import pathlib

import lab_driver
import numpy as np
import pytest
from fakes import SeenInputsChip

from sb3_photonic_snn import PhotonicSNNTD3
from sb3_photonic_snn.calibration import calibrate, spgd_calibrate, tiled_ceiling
from sb3_photonic_snn.photonics import (
    EnergySpec,
    SimulatedChip,
    TiledChip,
    cosine_similarity,
    estimate,
    tiled_estimate,
)


def _fixed_tiles(count: int, n: int = 2) -> list[lab_driver.LabChip]:
    rng = np.random.default_rng(0)
    tiles = []
    for _ in range(count):
        chip = lab_driver.LabChip(n=n)
        chip.set_voltages(rng.uniform(0, chip.span, chip.n_controls))
        tiles.append(chip)
    return tiles


def test_a_tiled_layer_computes_the_block_matrix_assembled_by_hand():
    tiles = _fixed_tiles(6)  # a 3x5 layer on 2x2 tiles: a grid of 2 x 3, padded at the edges
    tiled = TiledChip(tiles, (3, 5))
    tiled.scales = np.array([1.0, 2.0, 0.5, -1.0, 3.0, 1.5])
    m = [t.matrix() * s for t, s in zip(tiles, tiled.scales, strict=True)]
    by_hand = np.block([[m[0], m[1], m[2]], [m[3], m[4], m[5]]])[:3, :5]
    x = np.random.default_rng(1).uniform(-1, 1, (7, 5))
    np.testing.assert_allclose(tiled.measure(x), x @ by_hand.T, rtol=1e-12, atol=1e-12)
    assert (tiled.grid, tiled.n_inputs, tiled.n_outputs, tiled.n_controls) == ((2, 3), 5, 3, 6 * 4)
    w = np.arange(15.0).reshape(3, 5)
    assert tiled.block(w, 5).tolist() == [[14.0, 0.0], [0.0, 0.0]]  # the corner block, padded with zeros
    np.testing.assert_array_equal(tiled.assemble([tiled.block(w, k) for k in range(6)]), w)
    v = np.concatenate([t.get_voltages() for t in tiles])
    np.testing.assert_array_equal(tiled.get_voltages(), v)


def test_one_chip_reprogrammed_per_tile_computes_the_same_layer():
    tiles = _fixed_tiles(4)
    several = TiledChip(tiles, (4, 4))
    one = TiledChip.reprogrammed(lab_driver.LabChip(n=2), (4, 4), reprogram_s=1e-4)
    one.set_voltages(several.get_voltages())
    x = np.random.default_rng(2).uniform(-1, 1, (3, 4))
    np.testing.assert_allclose(one.measure(x), several.measure(x), rtol=1e-12)
    assert one.reprogrammings == 4 and one.static_only and not several.static_only
    with pytest.raises(ValueError, match="exactly one backend"):
        TiledChip(tiles, (4, 4), reprogram=True)
    with pytest.raises(ValueError, match="needs 4 chips"):
        TiledChip(tiles[:3], (4, 4))


def test_a_tiled_chips_description_rebuilds_it_with_its_reprogramming_time():
    one = TiledChip.reprogrammed(SimulatedChip("paper", 3, "typical", seed=0), (6, 3), reprogram_s=2.5e-4)
    again = TiledChip.from_description(one.describe(), SimulatedChip.from_description)
    assert (again.reprogram, again.reprogram_s, again.grid) == (True, 2.5e-4, one.grid)
    assert again.describe() == one.describe()


def test_the_tiled_ceiling_is_the_norm_weighted_root_mean_square_of_the_tiles():
    blocks = [np.full((1, 1), 3.0), np.full((1, 1), 4.0)]  # |W| = 5
    assert tiled_ceiling(blocks, [1.0, 0.5]) == pytest.approx(math.sqrt(9 + 4) / 5)


def test_tiles_are_calibrated_one_by_one_as_single_chips_are():
    w = np.random.default_rng(0).normal(0, 0.4, (6, 6))

    def chips():
        return [SimulatedChip("svd", 3, "typical", seed=20 + k) for k in range(4)]

    kwargs = dict(init="random", iterations=40, seed=0)
    tiled = TiledChip(chips(), (6, 6))
    result = calibrate(tiled, w, **kwargs)
    alone = [spgd_calibrate(c, tiled.block(w, k), **kwargs) for k, c in enumerate(chips())]
    np.testing.assert_array_equal(result.equivalent, tiled.assemble([r.equivalent for r in alone]))
    assert [t["cosine"] for t in result.tiles] == [r.cosine for r in alone]
    assert [t["tile"] for t in result.tiles] == [[0, 0], [0, 1], [1, 0], [1, 1]]  # (row, column), row-major
    for key in ("n_measurements", "stop", "gain"):
        assert [t[key] for t in result.tiles] == [getattr(r, key) for r in alone]
    # the tiles' own times lie inside the layer's
    assert 0 < sum(t["wall_time_s"] for t in result.tiles) <= result.wall_time_s
    assert result.n_measurements == sum(r.n_measurements for r in alone)
    # the layer's history runs through the tiles in turn, its measurement counts carried on
    assert result.cosine_history == [c for r in alone for c in r.cosine_history]
    offsets = np.cumsum([0] + [r.n_measurements for r in alone])
    assert result.measurements_history == [
        int(off) + m for r, off in zip(alone, offsets, strict=False) for m in r.measurements_history
    ]
    gains = np.array([r.gain for r in alone])
    np.testing.assert_allclose(tiled.scales * result.gain, gains)  # one layer gain, a scale per tile
    assert result.gain == pytest.approx(np.median(np.abs(gains)))
    assert result.ceiling == pytest.approx(1.0)  # svd tiles: every tile's ceiling is 1
    x = np.random.default_rng(3).uniform(-1, 1, (4, 6))
    scale = np.abs(x @ result.equivalent.T).max()  # the layer through the tiles reads its equivalent
    np.testing.assert_allclose(result.gain * tiled.measure(x), x @ result.equivalent.T, atol=0.05 * scale)


def test_a_tiled_calibration_far_below_its_ceiling_is_flagged_for_the_layer():
    """As one chip's: the layer's result carries a warning naming the layer's cosine against the tiled
    ceiling (besides each tile's own), and it is raised last."""
    w = np.random.default_rng(0).normal(0, 0.4, (6, 6))
    tiled = TiledChip([SimulatedChip("svd", 3, "typical", seed=20 + k) for k in range(4)], (6, 6))
    with pytest.warns(UserWarning) as caught:
        bad = calibrate(tiled, w, init="random", iterations=2, seed=0)
    assert bad.ceiling == pytest.approx(1.0) and bad.cosine < 0.9 * bad.ceiling
    assert f"cosine {bad.cosine:.4f}" in bad.warning and str(caught[-1].message) == bad.warning


def test_a_model_maps_onto_tiles_runs_live_and_comes_back_on_them(tmp_path):
    model = PhotonicSNNTD3(
        "SpikingMlpPolicy",
        "Pendulum-v1",
        policy_kwargs=dict(time_steps=1, net_arch=dict(pi=[6, 6], qf=[8])),
        seed=0,
    )
    tiled = TiledChip.of_chips((6, 6), lambda k: SimulatedChip("svd", 3, "typical", seed=k), 3)
    model.map_to_chip(tiled, install="live", init="random", iterations=20, seed=0)
    assert model.backend is tiled and len(model.calibration.tiles) == 4
    obs = np.random.default_rng(0).uniform(-1, 1, (5, 3)).astype(np.float32)
    model.save(tmp_path / "tiled.zip")
    loaded = PhotonicSNNTD3.load(tmp_path / "tiled.zip")
    assert isinstance(loaded.backend, TiledChip) and loaded.hardware_mode == "live"
    np.testing.assert_array_equal(loaded.backend.scales, tiled.scales)
    np.testing.assert_array_equal(loaded.backend.get_voltages(), model.calibration.voltages)
    loaded.install_hardware(loaded.hardware_layer("static"))
    model.install_hardware(model.hardware_layer("static"))
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], model.predict(obs, True)[0])
    one = TiledChip.reprogrammed(SimulatedChip("svd", 3, "typical", seed=0), (6, 6))
    model.map_to_chip(one, install="static", init="random", iterations=5, seed=0)
    with pytest.raises(ValueError, match="static mode only"):
        model.hardware_layer("live")


@pytest.mark.parametrize("electronics_ps", [0.0, 350.0])
def test_the_energy_table_counts_every_chip_or_the_reprogramming(electronics_ps):
    spec = EnergySpec(n=16, n_heaters=152, electronics_latency_ps=electronics_ps)
    one = estimate(spec)
    four = tiled_estimate(spec, 4)
    assert four["throughput_tops"] == pytest.approx(4 * one["throughput_tops"])
    assert four["power_w"]["total_w"] == pytest.approx(4 * one["power_w"]["total_w"])
    assert four["chips"] == 4 and four["latency_per_forward_s"] == pytest.approx(
        1 / spec.modulation_rate_hz + one["latency_ps"]["total"] * 1e-12
    )
    again = tiled_estimate(spec, 4, reprogram=True, reprogram_s=1e-4)
    forward = 4 * 1e-4 + 4 / spec.modulation_rate_hz + 4 * one["latency_ps"]["total"] * 1e-12
    assert again["latency_per_forward_s"] == pytest.approx(forward)
    assert again["throughput_tops"] == pytest.approx(2 * 16**2 * 4 / forward / 1e12)
    assert again["power_w"]["total_w"] == pytest.approx(one["power_w"]["total_w"])  # one chip
    assert again["duty"] == pytest.approx(4 / spec.modulation_rate_hz / forward)
    for e in (four, again):  # the efficiency of each: its useful throughput over its power (pJ = W / TOPS)
        assert e["tops_per_w"] == pytest.approx(e["throughput_tops"] / e["power_w"]["total_w"])
        assert e["energy_per_op_pj"] == pytest.approx(e["power_w"]["total_w"] / e["throughput_tops"])
    # three readouts averaged per forward: three vectors per tile, a third of the useful throughput
    period = 1 / spec.modulation_rate_hz
    averaged = tiled_estimate(spec, 4, reads=3)
    assert averaged["latency_per_forward_s"] == pytest.approx(four["latency_per_forward_s"] + 2 * period)
    assert averaged["throughput_tops"] == pytest.approx(four["throughput_tops"] / 3)
    assert averaged["energy_per_op_pj"] == pytest.approx(3 * four["energy_per_op_pj"])
    assert averaged["power_w"] == four["power_w"]  # the same chips, on all the time
    reprogrammed = tiled_estimate(spec, 4, reprogram=True, reprogram_s=1e-4, reads=3)
    assert reprogrammed["latency_per_forward_s"] == pytest.approx(forward + 4 * 2 * period)
    one_averaged = estimate(spec, reads=3)
    assert one_averaged["latency_ps"]["averaging"] == pytest.approx(2 * period * 1e12)
    assert one_averaged["latency_ps"]["total"] == pytest.approx(
        one["latency_ps"]["total"] + 2 * period * 1e12
    )
    with pytest.raises(ValueError, match="reads must be an int >= 1"):
        estimate(spec, reads=0)


@pytest.mark.slow
def test_hybrid_training_on_tiles_from_the_command_line(tmp_path, capsys):
    """hardware.tile_size: L2 (8x8) on 4 simulated 4x4 chips; the evaluate report counts all 4 chips."""
    import json

    from sb3_photonic_snn.cli import evaluate, train

    argv = [
        "--env", "Pendulum-v1", "--pipeline", "hybrid", "-f", str(tmp_path), "-n", "500", "--eval-freq", "-1",
        "--verbose", "0", "-params", "learning_starts:200",
        "hardware:dict(finetune_steps=200, tile_size=4, hardware_aware=False, calibration=dict(init='model', "
        "offsets='characterize', iterations=20))",
        "policy_kwargs:dict(time_steps=1, net_arch=dict(pi=[8, 8], qf=[16, 16]))",
    ]  # fmt: skip
    assert train.main(argv) == 0
    run = tmp_path / "photonic_snn_td3" / "Pendulum-v1_1"
    cal = json.loads((run / "calibration" / "result.json").read_text())
    assert cal["backend"]["backend"] == "TiledChip" and [t["tile"] for t in cal["tiles"]] == [
        [0, 0], [0, 1], [1, 0], [1, 1]
    ]  # fmt: skip
    model = str(run / "Pendulum-v1.zip")
    assert (
        evaluate.main(["--model", model, "--episodes", "1", "--states", "20", "--out", str(tmp_path / "r")])
        == 0
    )
    report = json.loads((tmp_path / "r" / "report.json").read_text())
    energy = report["energy_estimate"]
    assert (energy["tiles"], energy["chips"]) == (4, 4) and len(report["heaters"]["per_control_mw"]) == 4 * 14
    assert energy["throughput_tops"] == pytest.approx(4 * 2 * 4**2 * 4.883e9 / 1e12)
    assert "| tiles | 4 (a chip each" in (tmp_path / "r" / "report.md").read_text()
    capsys.readouterr()


@pytest.mark.heavy
def test_an_edge_tiles_padding_is_fitted_free_so_a_lone_column_maps_exactly():
    """An 8 x 9 layer on 8 x 8 ideal paper tiles: the second tile uses one column.  Zero padding is a
    target the paper topology cannot reach (its ceiling is far below 1); the column alone is a column of
    an orthogonal matrix, so it can be realized exactly, and the tile maps it to ~1."""
    from sb3_photonic_snn.photonics import expressivity_ceiling
    from sb3_photonic_snn.photonics.programming import fit_paper

    w = np.random.default_rng(1).normal(0, 0.4, (8, 9))
    tiled = TiledChip.of_chips((8, 9), lambda k: SimulatedChip("paper", 8, "ideal", seed=k), 8)
    zero_padded = tiled.block(w, 1)
    assert expressivity_ceiling(zero_padded, "paper") < 0.9
    mask = np.zeros((8, 8), dtype=bool)
    mask[:, 0] = True
    assert fit_paper(zero_padded, 8, mask=mask)[2] == pytest.approx(1.0, abs=1e-6)
    result = calibrate(tiled, w, init="model", iterations=50, seed=0)
    assert result.tiles[1]["ceiling"] == pytest.approx(1.0, abs=1e-6)
    assert result.tiles[1]["cosine"] > 0.999
    edge = result.equivalent[:, 8]  # the layer's equivalent is the used part of each tile
    assert edge @ w[:, 8] / np.linalg.norm(edge) / np.linalg.norm(w[:, 8]) > 0.999


def test_an_edge_tiles_free_padding_does_not_outshine_its_used_part():
    """A trained block (16 x 10, the last column tile of a 64 x 170 population-coded L1) on a 16 x 16
    typical paper tile.  The fit of the used part is free to send the used inputs' light out of the
    block and fill the padding with a bright rest: before the brightness was counted on the used part,
    its padding was 290,000 times the block, so the tile calibrated to the padding and its used part
    came out at cosine 0.01 with a gain of 480,000, and the layer's at 0.002."""
    from sb3_photonic_snn.calibration.tiled import _completed

    block = np.load(pathlib.Path(__file__).parent / "data" / "edge_block_16x10.npy")
    w = np.zeros((16, 26))
    w[:, 16:] = block
    w[:, :16] = np.random.default_rng(0).normal(0, 0.3, (16, 16))
    tiled = TiledChip.of_chips(w.shape, lambda k: SimulatedChip("paper", 16, "typical", seed=1000 + k), 16)
    target, ceiling = _completed(tiled, tiled.block(w, 1), 1)
    assert ceiling > 0.9
    assert np.linalg.norm(target) < 10 * np.linalg.norm(block)  # the padding stays of the block's scale
    result = calibrate(tiled, w, init="model", offsets="characterize", iterations=10, seed=0)
    edge = result.equivalent[:, 16:]
    assert cosine_similarity(edge, block) > 0.8 and 0.5 < result.tiles[1]["gain"] / result.gain < 2


def test_a_tiled_layer_refuses_bad_shapes_tiles_and_reprogramming_times():
    two = _fixed_tiles(1)
    for shape in ((0, 3), (3, 0)):
        with pytest.raises(ValueError, match="positive sizes"):
            TiledChip.reprogrammed(two[0], shape)
    odd = lab_driver.LabChip(n=2)
    odd.n_outputs = 3  # not square
    with pytest.raises(ValueError, match="square chip of one size"):
        TiledChip([odd], (2, 2))
    with pytest.raises(ValueError, match="square chip of one size"):
        TiledChip([lab_driver.LabChip(n=2), lab_driver.LabChip(n=3)], (2, 4))
    for seconds in (-1e-6, math.inf, math.nan):
        with pytest.raises(ValueError, match="reprogram_s"):
            TiledChip.reprogrammed(two[0], (2, 2), reprogram_s=seconds)
    assert TiledChip.reprogrammed(two[0], (2, 2), reprogram_s=0.0).reprogram_s == 0.0
    assert TiledChip.reprogrammed(two[0], (1, 1)).grid == (1, 1)  # the smallest layer: one padded tile


def test_of_chips_builds_one_chip_per_tile_row_major_and_the_reprogramming_default():
    made = []

    def make(k):
        made.append(k)
        return lab_driver.LabChip(n=2, serial=f"T{k}")

    tiled = TiledChip.of_chips((5, 3), make, 2)  # ceil(5/2) = 3 rows of ceil(3/2) = 2 tiles
    assert made == list(range(6)) and tiled.grid == (3, 2) and tiled.n_tiles == 6
    assert [c.serial for c in tiled.chips] == [f"T{k}" for k in range(6)]
    assert [tiled.tile_index(k) for k in (0, 1, 2, 5)] == [(0, 0), (0, 1), (1, 0), (2, 1)]
    assert not tiled.reprogram and tiled.reprogram_s == 100e-6  # tiles.py: 100 us per reprogramming
    np.testing.assert_array_equal(tiled.scales, np.ones(6))
    one = TiledChip.reprogrammed(lab_driver.LabChip(n=2), (5, 3))
    assert one.reprogram and one.reprogram_s == 100e-6 and one.n_controls == 6 * 4


def test_a_reprogrammed_chip_starts_every_tile_at_its_voltages_and_reprograms_only_on_change():
    chip = lab_driver.LabChip(n=2)
    chip.set_voltages(np.full(4, 1.5))
    one = TiledChip.reprogrammed(chip, (2, 2))  # a single tile
    np.testing.assert_array_equal(one.get_voltages(), np.full(4, 1.5))
    x = np.ones((1, 2))
    one.measure(x)
    assert one.reprogrammings == 0  # the chip already holds the tile's voltages
    one.set_voltages(np.full(4, 2.5))
    np.testing.assert_array_equal(chip.get_voltages(), np.full(4, 1.5))  # set when the tile computes
    one.measure(x)
    one.measure(x)
    assert one.reprogrammings == 1 and np.all(chip.get_voltages() == 2.5)
    four = TiledChip.reprogrammed(lab_driver.LabChip(n=2), (4, 4))
    four.set_voltages(np.arange(16.0) / 4)
    four.measure(np.ones((1, 4)))
    four.measure(np.ones((1, 4)))
    assert four.reprogrammings == 8  # each forward reprograms the chip for each of the four tiles


def test_a_tiled_layers_bounds_are_each_tiles_own_and_are_enforced():
    tiles = [lab_driver.LabChip(n=2, span=s) for s in (1.0, 2.0, 3.0, 4.0)]
    tiled = TiledChip(tiles, (4, 4))
    lo, hi = tiled.voltage_bounds
    np.testing.assert_array_equal(lo, np.zeros(16))
    np.testing.assert_array_equal(hi, np.repeat([1.0, 2.0, 3.0, 4.0], 4))
    one = TiledChip.reprogrammed(lab_driver.LabChip(n=2, span=2.0), (4, 4))
    np.testing.assert_array_equal(one.voltage_bounds[1], np.full(16, 2.0))
    v = hi.copy()
    v[3] = 1.5  # above the first tile's 1 V, below every other tile's top
    with pytest.raises(ValueError, match="outside the bounds"):
        tiled.set_voltages(v)
    with pytest.raises(ValueError, match="expected 16 voltages"):
        tiled.set_voltages(hi[:-1])
    tiled.set_voltages(hi)  # the tops themselves are in range
    np.testing.assert_array_equal(tiles[3].get_voltages(), np.full(4, 4.0))


def test_a_tiled_layer_measures_tensors_and_single_vectors():
    import torch as th

    tiled = TiledChip(_fixed_tiles(6), (3, 5))
    x = np.random.default_rng(0).uniform(-1, 1, (2, 5))
    y = tiled.measure(x)
    np.testing.assert_array_equal(tiled.measure(th.as_tensor(x)), y)
    np.testing.assert_array_equal(tiled.measure(th.as_tensor(x).requires_grad_(True)), y)  # detached
    np.testing.assert_allclose(tiled.measure(x[0]), y[:1], rtol=1e-12)


def test_a_tiled_layers_heater_powers_are_its_tiles_in_order():
    tiles = [SimulatedChip("svd", 2, "ideal", seed=k) for k in range(4)]
    for k, chip in enumerate(tiles):
        chip.set_voltages(np.full(4, 1.0 + k))
    tiled = TiledChip(tiles, (4, 4))
    np.testing.assert_array_equal(
        tiled.heater_powers_w(), np.concatenate([c.heater_powers_w() for c in tiles])
    )
    one = TiledChip.reprogrammed(SimulatedChip("svd", 2, "ideal"), (4, 4))
    one.set_voltages(tiled.get_voltages())
    np.testing.assert_allclose(one.heater_powers_w(), tiled.heater_powers_w())  # each at its own table
    with pytest.raises(AttributeError, match="heater_powers_w"):
        TiledChip(_fixed_tiles(1), (2, 2)).heater_powers_w()


def test_a_tiled_chips_description_round_trips_its_scales_and_defaults_what_it_lacks():
    tiled = TiledChip.of_chips((4, 3), lambda k: SimulatedChip("svd", 2, "ideal", seed=k), 2)
    tiled.scales = np.array([1.0, -2.0, 0.5, 3.0])
    desc = tiled.describe()
    assert (desc["n_inputs"], desc["n_outputs"], desc["n_controls"], desc["tile_n"]) == (3, 4, 16, 2)
    assert desc["grid"] == [2, 2] and desc["reprogram"] is False and desc["backend"] == "TiledChip"
    again = TiledChip.from_description(desc, SimulatedChip.from_description)
    np.testing.assert_array_equal(again.scales, tiled.scales)
    assert again.describe() == desc
    bare = {k: v for k, v in desc.items() if k not in ("reprogram", "reprogram_s", "scales")}
    rebuilt = TiledChip.from_description(bare, SimulatedChip.from_description)
    assert not rebuilt.reprogram and rebuilt.reprogram_s == 100e-6
    np.testing.assert_array_equal(rebuilt.scales, np.ones(4))
    for scales in ([1.0, 1.0, 1.0], [1.0, 1.0, np.nan, 1.0]):
        with pytest.raises(ValueError, match="4 finite scales"):
            TiledChip.from_description({**desc, "scales": scales}, SimulatedChip.from_description)
    text = repr(tiled)
    assert all(part in text for part in ("4x3", "2x2 tiles of 2", "4 chips"))
    text = repr(TiledChip.reprogrammed(SimulatedChip("svd", 2, "ideal"), (6, 3)))
    assert all(part in text for part in ("6x3", "3x2 tiles of 2", "one chip reprogrammed"))


def test_a_data_probe_sends_each_tile_its_columns_of_the_inputs_zero_padded():
    """A 6 x 5 layer on 3 x 3 svd tiles: tile column 0 reads inputs 0-2, column 1 inputs 3-4 and a
    zero for the padding, as worked out here by hand; each tile's result is its own calibration with
    those inputs."""
    w = np.random.default_rng(0).normal(size=(6, 5))
    x = np.random.default_rng(1).uniform(0, 1, (7, 5))
    by_column = [x[:, :3], np.concatenate([x[:, 3:], np.zeros((7, 1))], 1)]
    chips = [SeenInputsChip("svd", 3, "typical", seed=k) for k in range(4)]
    kwargs = dict(init="random", iterations=3, probe="data", seed=0)
    tiled = TiledChip(chips, (6, 5))
    result = calibrate(tiled, w, probe_inputs=x, **kwargs)
    alone = []
    for k, chip in enumerate(chips):
        probes = [seen for seen in chip.seen if seen.shape == (7, 3)]
        assert len(probes) == 1 + 2 * 3  # the start, then two readings per SPGD iteration
        for seen in probes:
            np.testing.assert_array_equal(seen, by_column[k % 2])
        fresh = SimulatedChip("svd", 3, "typical", seed=k)
        alone.append(spgd_calibrate(fresh, tiled.block(w, k), probe_inputs=by_column[k % 2], **kwargs))
    np.testing.assert_array_equal(result.equivalent, tiled.assemble([r.equivalent for r in alone]))


def test_a_tile_that_fails_ends_the_run_keeping_the_tiles_done_and_naming_the_tile():
    w = np.random.default_rng(0).normal(size=(6, 6))
    chips = [SeenInputsChip("svd", 3, "typical", seed=k) for k in range(4)]
    chips[1].fail_after = 2  # tile (0, 1) loses its driver during its search
    before = [c.get_voltages() for c in chips]
    result = calibrate(TiledChip(chips, (6, 6)), w, init="random", iterations=5, seed=0)
    assert result.error.startswith("tile [0, 1]: ") and "driver lost the chip" in result.error
    assert result.stop == "error" and [t["tile"] for t in result.tiles] == [[0, 0], [0, 1]]
    for k in (2, 3):  # the tiles never reached keep their voltages and count nothing
        np.testing.assert_array_equal(chips[k].get_voltages(), before[k])
        assert chips[k].seen == []
    assert result.n_measurements == sum(t["n_measurements"] for t in result.tiles)
    assert result.read_noise_std is None  # a layer's noise needs every tile's


def test_a_tiled_calibration_refuses_a_target_of_another_shape_or_with_an_empty_tile():
    tiled = TiledChip([SimulatedChip("svd", 3, "typical", seed=k) for k in range(4)], (6, 6))
    with pytest.raises(ValueError, match=r"target has shape \(6, 5\), but the tiled layer computes \(6, 6\)"):
        calibrate(tiled, np.ones((6, 5)), iterations=2)
    w = np.ones((6, 6))
    w[3:, :3] = 0.0  # tile (1, 0): row block 1, column block 0
    with pytest.raises(ValueError, match=r"tiles \[2\] have an all-zero block"):
        calibrate(tiled, w, iterations=2)
