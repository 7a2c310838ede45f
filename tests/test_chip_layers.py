"""Any layer of the actor on chips: L1 (rectangular), the hidden layers and the output layer, each in
its own slot of ``model.hardware``, through mapping, the fast path, save/load and the paper's metric."""

import json
import zipfile

import numpy as np
import pytest
import torch as th
from torch import nn
from zips import rewrite

from sb3_photonic_snn import PhotonicSNNTD3
from sb3_photonic_snn.cli.config import ConfigError
from sb3_photonic_snn.evaluation import hardware_vs_twin
from sb3_photonic_snn.mzi_layers import LiveMZILayer, PhaseMZILayer, StaticMZILayer
from sb3_photonic_snn.photonics import SimulatedChip, TiledChip, Topology
from sb3_photonic_snn.pipeline import HardwareConfig
from sb3_photonic_snn.pipeline.chips import LAYER_SEED_STEP, make_layer_chip
from sb3_photonic_snn.pipeline.hybrid import mapping_order, other_layers

KW = dict(time_steps=4, v_threshold=0.5, net_arch=dict(pi=[8, 8], qf=[16, 16]))
FAST = dict(init="model", iterations=30)


def model(**kw) -> PhotonicSNNTD3:
    return PhotonicSNNTD3("SpikingMlpPolicy", "Pendulum-v1", policy_kwargs={**KW, **kw}, seed=0)


def algo(**kw) -> PhotonicSNNTD3:
    """The model of :func:`model` with TD3 keyword arguments ``kw``."""
    return PhotonicSNNTD3("SpikingMlpPolicy", "Pendulum-v1", policy_kwargs=KW, seed=0, **kw)


def states(n: int = 64) -> np.ndarray:
    return np.random.default_rng(0).uniform(-1, 1, (n, 3)).astype(np.float32)


def tiles(shape, preset="ideal", n=4, seed=0) -> TiledChip:
    return TiledChip.of_chips(shape, lambda k: SimulatedChip("paper", n, preset, seed=seed + k), n)


def test_the_macs_on_chips_count_each_layer_as_the_actor_computes_it():
    m = model()  # Pendulum: 3 -> 8 -> 8 -> 1, T = 4
    actor = m.policy.actor
    # by hand: L1 once (constant input), L2 T times, the output layer once (on the rate)
    assert actor.layer_macs() == [3 * 8, 8 * 8 * 4, 8 * 1]
    assert m.hardware.chip_fraction() == 0.0
    for layer in range(3):
        weight = actor.software_layer(layer).weight.detach().numpy()
        m.install_hardware(StaticMZILayer(weight, np.zeros(len(weight))), layer=layer)
        done = [24, 24 + 256, 24 + 256 + 8][layer]
        assert m.hardware.chip_fraction() == pytest.approx(done / 288)
    m.remove_hardware(layer=0)
    assert m.hardware.chip_fraction() == pytest.approx(264 / 288)


@pytest.mark.parametrize("layer", [0, 1, 2, -1])
def test_a_matrix_in_any_slot_acts_as_that_matrix_in_the_software_network(layer):
    m, reference = model(), model()
    index = layer % 3
    linear = reference.policy.actor.software_layer(index)
    changed = (linear.weight.detach() * 0.7 + 0.05).numpy()
    with th.no_grad():  # the reference: the same network with the matrix in its software Linear
        linear.weight.copy_(th.as_tensor(changed))
        for name in ("actor", "actor_target"):
            getattr(reference.policy, name).layer(index).weight.copy_(th.as_tensor(changed))
    bias = linear.bias.detach().numpy()
    m.install_hardware(StaticMZILayer(changed, bias), layer=layer)
    assert m.policy.actor.layer(index) is m.policy.actor_target.layer(index)
    np.testing.assert_allclose(m.predict(states())[0], reference.predict(states())[0], atol=1e-6)
    with m.software_path():  # the software layer is kept under the chip module
        assert isinstance(m.policy.actor.layer(index), nn.Linear)
        original = model().predict(states())[0]
        np.testing.assert_array_equal(m.predict(states())[0], original)
    assert isinstance(m.policy.actor.layer(index), StaticMZILayer)


@pytest.mark.heavy
def test_l1_and_the_output_layer_map_onto_tiles_and_come_back_from_the_zip(tmp_path):
    m = model()
    m.learn(300)  # a replay buffer, and weights away from their initialization
    r1 = m.map_to_chip(tiles((8, 3)), install="static", layer=0, **FAST)
    r3 = m.map_to_chip(tiles((1, 8)), install="static", layer=-1, **FAST)
    m.map_to_chip(SimulatedChip("paper", 8, "ideal"), install="static", **FAST)
    slots = {s.name: s for s in m.hardware.mapped()}
    assert list(slots) == ["L2", "L1", "L3"] and m.hardware.chip_fraction() == 1.0
    assert slots["L1"].calibration is r1 and slots["L3"].calibration is r3
    for slot in (slots["L1"], slots["L3"]):
        target = slot.actor.software_layer(slot.index).weight.detach().double().numpy()
        eq = slot.calibration.equivalent
        assert eq.shape == target.shape
        cosine = float(np.sum(eq * target) / np.linalg.norm(eq) / np.linalg.norm(target))
        assert cosine == pytest.approx(slot.calibration.cosine, abs=1e-9) and cosine > 0.9
        np.testing.assert_array_equal(slot.module().equivalent.numpy(), eq.astype(np.float32))
    actions = m.predict(states())[0]
    m.save(tmp_path / "m.zip")
    for safe in (False, True):
        back = PhotonicSNNTD3.load(tmp_path / "m.zip", safe=safe)
        loaded = {s.name: s for s in back.hardware.mapped()}
        assert list(loaded) == ["L2", "L1", "L3"] and back.hardware.chip_fraction() == 1.0
        for name in ("L1", "L3"):
            assert isinstance(loaded[name].backend, TiledChip) and loaded[name].mode == "static"
            np.testing.assert_array_equal(loaded[name].calibration.voltages, slots[name].calibration.voltages)
            np.testing.assert_array_equal(
                loaded[name].backend.get_voltages(), slots[name].calibration.voltages
            )
        np.testing.assert_array_equal(back.predict(states())[0], actions)


@pytest.mark.heavy
def test_the_papers_metric_runs_every_mapped_layer_live():
    m = model()
    m.learn(300)
    assert m.hardware.mapped() == []
    with pytest.raises(ValueError, match="calibrated model"):
        hardware_vs_twin(m, states())
    m.map_to_chip(tiles((8, 3)), install="static", layer=0, **FAST)  # L1 alone, on noise-free chips
    assert hardware_vs_twin(m, states())["mean_pct"] == pytest.approx(0.0, abs=1e-4)
    m.map_to_chip(tiles((1, 8), preset="typical"), install="static", layer=2, **FAST)  # read noise
    noisy = hardware_vs_twin(m, states())
    assert noisy["mean_pct"] > 1e-3
    with m.hardware.every_chip("live"):
        assert all(isinstance(s.module(), LiveMZILayer) for s in m.hardware.mapped())
    assert all(isinstance(s.module(), StaticMZILayer) for s in m.hardware.mapped())


def test_the_margin_hinges_every_population_a_static_chip_layer_feeds_with_that_chips_noise():
    m = algo(threshold_margin=0.5)
    m.learn(200)
    m.map_to_chip(tiles((8, 3), preset="typical"), install="static", layer=0, **FAST)
    m.map_to_chip(tiles((1, 8), preset="typical"), install="static", layer=2, **FAST)  # feeds no LIF
    (margin,) = m._fast.actor_passes()[0].margins
    assert margin.layer == 0  # L1 feeds LIF1; the output layer's hinge would have no membranes
    m.map_to_chip(tiles((8, 8), preset="typical", seed=9), install="static", layer=1, **FAST)
    margins = m._fast.actor_passes()[0].margins
    assert sorted(g.layer for g in margins) == [0, 1]
    actor = m.policy.actor
    for g in margins:  # by hand: 3 stds of the slot's own chip, grown as sqrt(sum beta^2k) over the steps
        beta, noise = actor.neurons[g.layer].config.beta, m.hardware.slot(g.layer).calibration.read_noise_std
        growth = np.sqrt(np.cumsum(beta ** (2 * np.arange(actor.time_steps))))
        np.testing.assert_allclose(g.width[:, 0, :], 3 * growth[:, None] * np.asarray(noise)[None], rtol=1e-6)
        assert g.weight == 0.5
    m.learn(100, reset_num_timesteps=False)
    assert 0 < m.logger.name_to_value["train/margin_band_fraction"] <= 1


def test_a_slot_without_its_calibration_or_its_chip_names_what_is_missing():
    m = model()
    with pytest.raises(ValueError, match=r"no calibration of L1 yet: map it onto a chip first"):
        m.hardware.slot(0).build("static")
    m.map_to_chip(tiles((8, 3)), layer=0, **FAST)
    slot = m.hardware.slot(0)
    slot.backend = None  # a model loaded without its chip
    assert isinstance(slot.build("static"), StaticMZILayer)  # the twin needs no chip
    with pytest.raises(ValueError, match=r"^live mode needs a backend: set model.backend to the chip$"):
        slot.build("live")
    with pytest.raises(ValueError, match=r"unknown hardware mode 'dynamic'"):
        slot.build("dynamic")


def test_any_slot_trains_hardware_aware_on_tiles_as_each_tile_realizes_its_block():
    """L1 (8 x 3) as phase tiles of 4 (a 2 x 1 grid, one padded input column): each tile's block is its
    own ``g_k * ideal_matrix(phases_k)`` on the columns the layer uses (worked out here tile by tile),
    and the actor acts as the software network with that matrix."""
    m, reference = model(), model()
    with pytest.raises(ValueError, match="tile_size"):
        m.enable_hardware_aware("paper", layer=0)  # 8 x 3: no single square chip
    layer = m.enable_hardware_aware("paper", layer=0, tile_size=4)
    assert m.policy.actor.layer(0) is layer and m.policy.actor_target.layer(0) is layer
    assert m.hardware.slot(0).mode == "phase" and m.hardware.chip_fraction() == 0.0
    topology, weight = Topology.build("paper", 4), layer.weight().detach().double().numpy()
    for k in range(2):  # tile k holds rows 4k..4k+3 and the three input columns
        block = np.exp(layer.log_gain[k].item()) * topology.ideal_matrix(layer.phases[k].detach()).numpy()
        np.testing.assert_allclose(weight[4 * k : 4 * k + 4], block[:, :3], rtol=1e-6, atol=1e-7)
    software = reference.policy.actor.software_layer(0)
    with th.no_grad():
        for name in ("actor", "actor_target"):
            getattr(reference.policy, name).layer(0).weight.copy_(th.as_tensor(weight))
    obs = states()
    np.testing.assert_allclose(m.predict(obs)[0], reference.predict(obs)[0], atol=1e-5)
    assert software.weight.shape == (8, 3)
    with pytest.raises(ValueError, match="not a layer of this actor"):
        m.map_to_chip(tiles((8, 3)), layer=3)


def test_the_fast_path_trains_tiled_phase_layers_as_sb3s_train_does(monkeypatch, tmp_path):
    """Every layer in phase tiles of 4: six gradient steps on one batch move each tile's phases and
    gains, and the fast path's hand-written passes (the mesh model on arrays, all tiles at once) end
    where SB3's own ``train`` with autograd does (the phase layers kept out of its Polyak update)."""
    from batches import assert_same_policies, train_on_one_batch

    fast, slow = algo(learning_starts=0), algo(learning_starts=0, fast=False)
    for m in (fast, slow):
        for layer in (0, 1, 2):
            m.enable_hardware_aware("paper", layer=None if layer == 1 else layer, tile_size=4)
    slow.policy.load_state_dict(fast.policy.state_dict())
    layers = [[m.policy.actor.layer(i) for i in range(3)] for m in (fast, slow)]
    for a, b in zip(*layers, strict=True):
        b.load_state_dict(a.state_dict())
    assert fast._fast.actor_passes()[0] is not None and not slow._fast.ok
    start = [[p.detach().clone() for p in layer.parameters()] for layer in layers[0]]
    train_on_one_batch([fast, slow], monkeypatch, tmp_path)  # three actor updates (policy delay 2)
    for a, b, first in zip(*layers, start, strict=True):
        for p, q, p0 in zip(a.parameters(), b.parameters(), first, strict=True):
            assert (p - p0).abs().max() > 1e-6  # they did train
            th.testing.assert_close(p, q, rtol=1e-5, atol=1e-6)
    assert_same_policies(fast, slow)


def test_a_phase_layers_step_size_follows_the_actors_schedule():
    m = algo(learning_starts=50, learning_rate=lambda progress: 1e-3 * progress)
    m.enable_hardware_aware("paper", layer=0, tile_size=4)
    m.learn(150)
    lr = m.actor.optimizer.param_groups[0]["lr"]
    assert lr < 1e-4  # near the end of the schedule (1e-3 at the start)
    assert [g["lr"] for o in m.hardware.phase_optimizers() for g in o.param_groups] == [lr, lr]


def test_a_tiled_phase_layer_comes_back_from_the_zip_and_maps_onto_its_tiles(tmp_path):
    """A checkpoint of the hardware-aware stage holds every tile's phases: the loaded model acts the
    same; mapped onto ideal tiles, the trained layer is realized (cosine > 0.99, where the software
    weight it came from reaches only its tiled ceiling), and its weight goes back to the software
    layer when the chip takes its place."""
    m = algo(learning_starts=50)
    m.enable_hardware_aware("paper", layer=0, tile_size=4)
    m.enable_hardware_aware("paper", layer=-1, tile_size=4)
    m.learn(120)
    m.save(tmp_path / "phases.zip")
    loaded = PhotonicSNNTD3.load(tmp_path / "phases.zip")
    for i in (0, 2):
        a, b = m.policy.actor.layer(i), loaded.policy.actor.layer(i)
        assert type(b) is type(a) and loaded.hardware.slot(i).mode == "phase"
        th.testing.assert_close(b.weight(), a.weight(), rtol=0, atol=0)
    obs = states()
    np.testing.assert_array_equal(m.predict(obs)[0], loaded.predict(obs)[0])
    assert loaded.hardware.phase_optimizers()  # their own Adam again, as after enable_hardware_aware
    state = json.loads(zipfile.ZipFile(tmp_path / "phases.zip").read("hardware/state.json"))
    state["layers"][0]["phase_layer"]["tiled_shape"] = [8, 4]  # a file of another actor's L1
    crafted = rewrite(tmp_path / "phases.zip", tmp_path / "other.zip",
                      replace={"hardware/state.json": json.dumps(state).encode()})  # fmt: skip
    with pytest.raises(ValueError, match=r"'hardware/L1_phases.npy' is for a 8x4 layer .* layer is 8x3"):
        PhotonicSNNTD3.load(crafted)
    trained = loaded.policy.actor.layer(0).weight().detach()
    result = loaded.map_to_chip(tiles((8, 3)), install="static", layer=0, **FAST)
    assert result.cosine > 0.99
    for actor in (loaded.policy.actor, loaded.policy.actor_target):  # both software layers take it
        th.testing.assert_close(actor.software_layer(0).weight, trained)
    assert loaded.hardware.slot(0).mode == "static" and loaded.hardware.phase_slots()[0].index == 2


def test_the_hybrid_pipeline_picks_its_layers_and_their_chips():
    m = model()

    def hw(**block):
        return HardwareConfig.parse(block)

    assert mapping_order(m, HardwareConfig()) == [None] and mapping_order(m, hw(layers="mzi")) == [None]
    assert mapping_order(m, hw(layers="all")) == [0, None, 2]  # input to output, None: the MZI layer
    assert mapping_order(m, hw(layers=[-1, 1])) == [2, None]  # the list's own order
    assert mapping_order(m, hw(layers=[2, 0])) == [None, 2, 0]  # the MZI layer first when left out
    assert other_layers(m, hw(layers="all")) == [0, 2]
    with pytest.raises(ConfigError, match=r"hardware\.layers"):
        other_layers(m, hw(layers=[3]))
    one = make_layer_chip(m, hw(preset="typical", chip_seed=5), 0)  # one chip as large as the layer
    assert (one.shape, one.grid, one.tile_n) == ((8, 3), (1, 1), 8)
    assert one.chips[0].describe()["seed"] == 5 + LAYER_SEED_STEP
    assert one.chips[0].describe()["topology"] == "paper"
    svd = make_layer_chip(m, hw(topology="paper", layers_topology="svd"), 0)
    assert svd.chips[0].describe()["topology"] == "svd"
    tiled = make_layer_chip(m, hw(tile_size=4, chip_seed=0, mapping="paper"), 2)
    assert (tiled.shape, tiled.grid) == ((1, 8), (1, 2))
    assert [c.describe()["seed"] for c in tiled.chips] == [3 * LAYER_SEED_STEP, 3 * LAYER_SEED_STEP + 1]


def test_a_live_output_layer_comes_back_live_on_its_rebuilt_chips(tmp_path):
    m = model()
    m.map_to_chip(tiles((1, 8), preset="typical"), install="live", layer=-1, **FAST)
    m.save(tmp_path / "m.zip")
    back = PhotonicSNNTD3.load(tmp_path / "m.zip")
    slot = back.hardware.slot(-1)
    assert isinstance(slot.module(), LiveMZILayer) and slot.mode == "live"
    assert slot.module().backend is slot.backend and isinstance(slot.backend, TiledChip)
    saved = m.hardware.slot(-1)
    np.testing.assert_array_equal(slot.backend.get_voltages(), saved.calibration.voltages)
    assert slot.backend.describe()["chips"] == saved.backend.describe()["chips"]  # the same chips rebuilt
    before = slot.backend.chips[0].n_measurements
    back.predict(states(4))
    assert slot.backend.chips[0].n_measurements > before  # every forward reads the chips


def test_each_slot_sees_the_inputs_its_layer_receives():
    m = model()
    actor, x = m.policy.actor, states(5)
    np.testing.assert_array_equal(m.hardware.slot(0).inputs(x), x.astype(np.float64))  # L1: observations
    with th.no_grad():
        spikes = actor.neurons[0](actor.linears[0](th.as_tensor(x)), time_steps=4)
        rate = actor.neurons[1](actor.linears[1](spikes.reshape(20, -1)).reshape(4, 5, -1)).mean(0)
    np.testing.assert_array_equal(m.hardware.slot(1).inputs(x), spikes.reshape(20, -1).double().numpy())
    np.testing.assert_allclose(m.hardware.slot(-1).inputs(x), rate.double().numpy(), atol=1e-7)  # the rate


def test_a_phase_start_programs_the_cheapest_heaters_and_measures_its_table_with_the_runs_seed():
    """``phase_start`` (after hardware-aware training): the trained phases, moved to the equivalent
    setting of least heater power (sum of V^2 never above the phases as trained), and with
    ``offsets='characterize'`` the table measured as ``characterize_offsets`` measures it with the
    settings' seed (0 when none is given)."""
    from sb3_photonic_snn.calibration import characterize_offsets
    from sb3_photonic_snn.mzi_layers import PhaseMZILayer, phase_start

    chip = SimulatedChip("paper", 4, "ideal", seed=0)
    phases = np.random.default_rng(1).uniform(0, 2 * np.pi, chip.n_controls)
    layer = PhaseMZILayer(chip.topology, phases, 1.0, np.zeros(4))
    cheapest = phase_start(layer, chip, {})["init"]
    as_trained = chip.phase_law.voltage_for(phases, 0.0)
    assert np.sum(cheapest**2) < np.sum(as_trained**2)  # random phases: some heater has a cheaper twin
    for settings, seed in (({}, 0), ({"seed": 3}, 3)):
        measured = phase_start(
            layer, SimulatedChip("paper", 4, "typical", seed=5), {**settings, "offsets": "characterize"}
        )["offsets"]
        reference = characterize_offsets(SimulatedChip("paper", 4, "typical", seed=5), seed=seed)
        np.testing.assert_array_equal(measured.offsets, reference.offsets)
        assert measured.n_measurements == reference.n_measurements


def test_chip_layers_copy_their_matrices_and_keep_the_inputs_dtype():
    """A layer holds its own float32 copy of the calibration's matrix and bias (a later change of the
    caller's arrays does not reach it), and a live layer answers in the actor's float32."""
    from sb3_photonic_snn.mzi_layers import DigitalSide, PhaseMZILayer

    equivalent, bias = np.eye(4), np.arange(4.0)
    static = StaticMZILayer(equivalent, bias)
    chip = SimulatedChip("paper", 4, "ideal", seed=0)
    live = LiveMZILayer(chip, 1.0, equivalent, bias)
    equivalent[:] = 0.0
    bias[:] = 0.0
    for layer in (static, live):
        assert layer.equivalent.dtype == layer.bias.dtype == th.float32
        np.testing.assert_array_equal(layer.equivalent.numpy(), np.eye(4))
        np.testing.assert_array_equal(layer.bias.numpy(), np.arange(4.0))
    assert live(th.ones(2, 4)).dtype == th.float32  # the chip reads in float64
    side = DigitalSide.start(np.arange(4.0))  # a float64 bias: the electronics compute in float32 too
    assert side.gain.dtype == side.bias.dtype == th.float32
    assert StaticMZILayer(np.eye(4), side.bias, None, side.gain)(th.ones(2, 4)).dtype == th.float32
    # a phase layer's weight is float32 (the actor's dtype) from float64 phases, for any gain > 0
    phase = PhaseMZILayer(chip.topology, np.zeros(chip.n_controls), 0.5, np.zeros(4))
    assert phase.weight().dtype == th.float32 and phase.bias.dtype == th.float32
    np.testing.assert_allclose(
        phase.weight().detach().numpy(),
        0.5 * chip.topology.ideal_matrix(th.zeros(chip.n_controls)).numpy(),
        rtol=1e-6,
    )


def test_the_mzi_slots_state_has_one_home_the_model_names_it():
    m = model()
    chip = SimulatedChip("paper", 8, "ideal")
    result = m.map_to_chip(chip, install="static", **FAST)
    slot = m.hardware.mzi
    assert (m.calibration, m.backend, m.hardware_mode) == (slot.calibration, slot.backend, slot.mode)
    assert slot.calibration is result and slot.backend is chip and slot.mode == "static"
    assert not {"calibration", "backend", "hardware_mode"} & set(vars(m))  # nothing kept twice
    m.hardware_mode = None  # a write through the model's name lands in the slot
    assert slot.mode is None


def test_live_layer_gradient_is_that_of_the_equivalent():
    eq = np.array([[1.0, 2.0], [-1.0, 0.5]])
    layer = LiveMZILayer(SimulatedChip("paper", 2, "ideal"), 1.0, eq, np.zeros(2))
    x = th.tensor([[1.0, 0.0], [0.0, 1.0]], requires_grad=True)
    layer(x).sum().backward()  # d(sum)/dx = 1^T W_eq for every row (straight-through)
    np.testing.assert_allclose(x.grad.numpy(), np.tile(eq.sum(0), (2, 1)), rtol=1e-6)


def test_phase_layer_from_a_weight_is_that_weight():
    w = np.random.default_rng(1).normal(size=(4, 4))
    layer = PhaseMZILayer.from_weight(Topology.build("svd", 4), w, np.zeros(4))
    np.testing.assert_allclose(layer.weight().detach().numpy(), w, atol=1e-5)  # svd is exact


def test_the_live_layer_applies_the_calibration_gain():
    chip = SimulatedChip("paper", 4, "ideal", seed=0)
    chip.set_voltages(np.full(chip.n_controls, 2.5))
    measured = chip.measure(np.eye(4)).T
    gain = 3.7  # the electronic gain that scales the passive chip up to the target
    equivalent, bias = gain * measured, np.array([0.1, -0.2, 0.3, 0.0])
    x = th.rand(5, 4)
    live = LiveMZILayer(chip, gain, equivalent, bias)(x)
    static = StaticMZILayer(equivalent, bias)(x)
    th.testing.assert_close(live, static, rtol=1e-5, atol=1e-5)
    th.testing.assert_close(
        static, x @ th.as_tensor(equivalent, dtype=th.float32).T + th.as_tensor(bias).float()
    )
