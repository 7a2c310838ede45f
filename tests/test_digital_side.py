"""The digital side of a chip layer (``model.chip_digital``): a per-output gain and bias after the chip's
reading, trained with the actor while the chip's matrix stays fixed; the same updates on the fast path
as in SB3's own ``train``, Polyak-averaged into the target actor's copy, saved with the chip state."""

import numpy as np
import pytest
import torch as th
from batches import assert_same_policies, fixed_batch, train_on_one_batch
from stable_baselines3.common.logger import configure

from sb3_photonic_snn import PhotonicSNNTD3
from sb3_photonic_snn.fast import kernels
from sb3_photonic_snn.mzi_layers import DigitalSide, LiveMZILayer, StaticMZILayer
from sb3_photonic_snn.photonics import SimulatedChip, TiledChip

KW = dict(time_steps=4, v_threshold=0.5, net_arch=dict(pi=[8, 8], qf=[16, 16]))
FAST_MAP = dict(init="model", iterations=20)
SHAPES = {0: (8, 3), 1: (8, 8), -1: (1, 8)}  # Pendulum: L1, L2 (the MZI layer), the output layer


def model(**kw) -> PhotonicSNNTD3:
    kw = {"chip_digital": True, "seed": 0, "learning_starts": 0, **kw}
    return PhotonicSNNTD3("SpikingMlpPolicy", "Pendulum-v1", policy_kwargs=KW, **kw)


def chip(shape: tuple[int, int], seed: int) -> TiledChip:
    return TiledChip.of_chips(shape, lambda k: SimulatedChip("paper", 4, "ideal", seed=seed + k), 4)


def whole_actor_on_chips(m: PhotonicSNNTD3, mode: str = "static") -> None:
    for layer, shape in SHAPES.items():
        m.map_to_chip(
            chip(shape, 10 * (layer + 2)), install=mode, layer=None if layer == 1 else layer, **FAST_MAP
        )


def sides(m: PhotonicSNNTD3) -> list[tuple[DigitalSide, DigitalSide]]:
    return [slot.digital for slot in m.hardware.mapped()]


def test_a_digital_side_multiplies_the_reading_and_adds_its_bias_with_the_gradients_by_hand():
    rng = np.random.default_rng(0)
    w, x = rng.normal(size=(3, 5)), th.tensor(rng.normal(size=(4, 5)), dtype=th.float32)
    side = DigitalSide(np.array([0.5, 2.0, -1.0]), np.array([0.1, 0.0, 0.3]))
    layer = StaticMZILayer(w, side.bias, None, side.gain)
    assert {id(p) for p in layer.parameters()} == {id(side.gain), id(side.bias)}  # shared, not copies
    y = layer(x)
    reading = x.double().numpy() @ w.T
    np.testing.assert_allclose(y.detach().numpy(), reading * [0.5, 2.0, -1.0] + [0.1, 0.0, 0.3], rtol=1e-5)
    g = th.tensor(rng.normal(size=(4, 3)), dtype=th.float32)
    y.backward(g)
    np.testing.assert_allclose(side.gain.grad.numpy(), (g.numpy() * reading).sum(0), rtol=1e-5)
    np.testing.assert_allclose(side.bias.grad.numpy(), g.numpy().sum(0), rtol=1e-5)
    with pytest.raises(TypeError, match="parameters"):
        StaticMZILayer(w, np.zeros(3), None, side.gain)  # a gain without the side's bias parameter


def test_without_the_flag_a_chip_layer_is_frozen_as_before():
    m = model(chip_digital=False)
    m.learn(120)
    m.map_to_chip(SimulatedChip("paper", 8, "ideal"), install="static", **FAST_MAP)
    layer = m.policy.actor.mzi_layer
    assert m.hardware.mzi.digital is None and layer.output_gain is None
    assert list(layer.parameters()) == [] and "bias" in dict(layer.named_buffers())


def test_each_slot_starts_as_mapped_and_the_target_gets_a_copy_of_its_own():
    m = model()
    m.learn(120)
    before = m.predict(np.zeros((5, 3), np.float32) + 0.3, deterministic=True)[0]
    whole_actor_on_chips(m)
    for layer in SHAPES:
        index = layer % 3
        actor_side, target_side = m.hardware.slot(None if layer == 1 else layer).digital
        software_bias = m.policy.actor.software_layer(index).bias.detach().numpy()
        np.testing.assert_array_equal(actor_side.gain.detach().numpy(), np.ones(SHAPES[layer][0]))
        np.testing.assert_array_equal(actor_side.bias.detach().numpy(), software_bias)
        assert m.policy.actor.layer(index).output_gain is actor_side.gain
        assert m.policy.actor_target.layer(index).output_gain is target_side.gain
        assert actor_side.gain is not target_side.gain
    # the modules act as the chip's matrices plus the software bias: as the frozen layers would
    frozen = model(chip_digital=False)
    frozen.set_parameters(m.get_parameters())
    for slot in m.hardware.mapped():
        frozen.install_hardware(
            StaticMZILayer(slot.calibration.equivalent, slot.target_bias()),
            layer=None if slot.is_mzi else slot.index,
        )
    obs = np.random.default_rng(1).uniform(-1, 1, (16, 3)).astype(np.float32)
    np.testing.assert_allclose(m.predict(obs)[0], frozen.predict(obs)[0], atol=1e-6)
    assert before.shape == (5, 1)


@pytest.mark.heavy
@pytest.mark.parametrize("mode", ["static", "live"])
def test_the_fast_path_trains_the_digital_sides_as_sb3s_train_does(mode, monkeypatch, tmp_path):
    # live: the fast path's actor update runs autograd through the chip modules; static: its own passes
    fast, slow = model(), model(fast=False)  # fresh optimizers on both sides
    for m in (fast, slow):
        whole_actor_on_chips(m, mode)
    slow.policy.load_state_dict(fast.policy.state_dict())
    for (a, at), (b, bt) in zip(sides(fast), sides(slow), strict=True):
        b.load_state_dict(a.state_dict())
        bt.load_state_dict(at.state_dict())
    assert (fast._fast.actor_passes()[0] is not None) == (mode == "static") and not slow._fast.ok
    start = [[p.detach().clone() for p in side.parameters()] for side, _ in sides(fast)]
    train_on_one_batch([fast, slow], monkeypatch, tmp_path)  # three actor updates (policy delay 2)
    for (a, at), (b, bt), first in zip(sides(fast), sides(slow), start, strict=True):
        for p, q, p0 in zip(a.parameters(), b.parameters(), first, strict=True):
            assert (p - p0).abs().max() > 1e-5  # they did train
            th.testing.assert_close(p, q, rtol=1e-5, atol=1e-6)
        for p, q in zip(at.parameters(), bt.parameters(), strict=True):
            th.testing.assert_close(p, q, rtol=1e-5, atol=1e-6)
    assert_same_policies(fast, slow)


@pytest.mark.heavy
def test_the_target_copy_follows_by_polyak_and_the_chip_matrices_stay(monkeypatch, tmp_path):
    m = model(policy_delay=1, tau=0.25)
    m.learn(120)
    whole_actor_on_chips(m)
    m.save(
        tmp_path / "checkpoint.zip"
    )  # a checkpoint swaps the chips out and back: the target keeps its copy
    for slot in m.hardware.mapped():
        index = slot.index
        assert m.policy.actor_target.layer(index).output_gain is slot.digital[1].gain
    matrices = [slot.calibration.equivalent.copy() for slot in m.hardware.mapped()]
    batch = fixed_batch(m)
    monkeypatch.setattr(kernels, "sample", lambda *a, **k: None)
    m.replay_buffer.sample = lambda *a, **k: batch
    m.set_logger(configure(str(tmp_path), []))
    target_before = [[p.detach().clone() for p in t.parameters()] for _, t in sides(m)]
    m.train(gradient_steps=1, batch_size=64)
    for (actor_side, target_side), before in zip(sides(m), target_before, strict=True):
        for p, t, t0 in zip(actor_side.parameters(), target_side.parameters(), before, strict=True):
            th.testing.assert_close(t, 0.75 * t0 + 0.25 * p, rtol=1e-6, atol=1e-7)  # SB3's Polyak, by hand
    for slot, matrix in zip(m.hardware.mapped(), matrices, strict=True):
        np.testing.assert_array_equal(slot.module().equivalent.numpy(), matrix.astype(np.float32))


@pytest.mark.heavy
def test_the_digital_sides_come_back_from_the_zip_and_a_new_mapping_starts_them_again(tmp_path):
    m = model()
    m.learn(120)
    whole_actor_on_chips(m)
    with th.no_grad():
        for actor_side, target_side in sides(m):
            for p in (*actor_side.parameters(), *target_side.parameters()):
                p.add_(th.randn_like(p) * 0.1)
    m.save(tmp_path / "m.zip")
    loaded = PhotonicSNNTD3.load(tmp_path / "m.zip")
    for (a, at), (b, bt) in zip(sides(m), sides(loaded), strict=True):
        for p, q in zip(
            [*a.parameters(), *at.parameters()], [*b.parameters(), *bt.parameters()], strict=True
        ):
            th.testing.assert_close(p, q, rtol=0, atol=0)
    obs = np.random.default_rng(2).uniform(-1, 1, (16, 3)).astype(np.float32)
    np.testing.assert_array_equal(m.predict(obs)[0], loaded.predict(obs)[0])
    assert loaded.chip_digital is True
    with loaded.hardware.every_chip("live"):  # the live chips get the same trained sides
        layer = loaded.policy.actor.layer(0)
        assert isinstance(layer, LiveMZILayer) and layer.output_gain is sides(loaded)[1][0].gain
    loaded.map_to_chip(chip(SHAPES[0], 20), install="static", layer=0, **FAST_MAP)
    side = loaded.hardware.slot(0).digital[0]
    np.testing.assert_array_equal(side.gain.detach().numpy(), np.ones(8))


@pytest.mark.heavy
def test_a_digital_entry_of_the_wrong_shape_is_refused_by_name(tmp_path):
    import zipfile

    m = model()
    m.learn(120)
    m.map_to_chip(SimulatedChip("paper", 8, "ideal"), install="static", **FAST_MAP)
    m.save(tmp_path / "m.zip")
    broken = tmp_path / "broken.zip"
    with zipfile.ZipFile(tmp_path / "m.zip") as src, zipfile.ZipFile(broken, "w") as dst:
        for item in src.infolist():
            data = src.read(item)
            if item.filename == "hardware/digital_gain.npy":
                import io

                buf = io.BytesIO()
                np.save(buf, np.ones(3))
                data = buf.getvalue()
            dst.writestr(item, data)
    with pytest.raises(ValueError, match=r"hardware/digital_gain\.npy.*8 real numbers"):
        PhotonicSNNTD3.load(broken)


def test_the_hardware_block_turns_the_digital_sides_on_for_the_chip_stage():
    from sb3_photonic_snn.pipeline import HardwareConfig
    from sb3_photonic_snn.pipeline.hybrid import chip_settings

    m = model(chip_digital=False)
    chip_settings(m, HardwareConfig.parse({"finetune_steps": 10, "digital": True}))
    assert m.chip_digital is True
    chip_settings(m, HardwareConfig.parse({"finetune_steps": 10}))  # off unless asked
    assert m.chip_digital is False
