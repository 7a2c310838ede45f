"""The hybrid pipeline as a library (sb3_photonic_snn.pipeline), as docs/pipeline.md uses it: the split,
the chip factory and the mapping callback inside one learn(), with the record of the stages; the probe
states of the hardware metrics, the same in every process."""

from __future__ import annotations

import numpy as np
import pytest

from sb3_photonic_snn import PhotonicSNNTD3
from sb3_photonic_snn.cli.config import ConfigError
from sb3_photonic_snn.photonics import SimulatedChip, TiledChip
from sb3_photonic_snn.pipeline import (
    HardwareConfig,
    HybridPipelineCallback,
    make_chip,
    probe_states,
    split_steps,
)


def spiking(width: int = 8, critic: int = 16, **kw) -> PhotonicSNNTD3:
    """A small spiking Pendulum-v1 model: a ``width`` x ``width`` actor, ``critic`` x ``critic`` critics;
    ``time_steps`` goes to the policy, the rest to TD3."""
    policy_kwargs = dict(net_arch=dict(pi=[width, width], qf=[critic, critic]))
    if "time_steps" in kw:
        policy_kwargs["time_steps"] = kw.pop("time_steps")
    return PhotonicSNNTD3("SpikingMlpPolicy", "Pendulum-v1", seed=0, policy_kwargs=policy_kwargs, **kw)


@pytest.mark.heavy
def test_the_pipeline_from_python_pretrains_maps_at_the_split_and_fine_tunes_on_the_chip(tmp_path):
    env_id, total = "Pendulum-v1", 500
    hw = HardwareConfig.parse({"finetune_steps": 200, "calibration": {"iterations": 20}})
    model = PhotonicSNNTD3(
        "SpikingMlpPolicy", env_id, learning_starts=100, seed=0,
        policy_kwargs=dict(time_steps=1, net_arch=dict(pi=[8, 8], qf=[16, 16])),
    )  # fmt: skip
    pretrain, finetune = split_steps(total, hw)
    assert (pretrain, finetune) == (300, 200)
    chip = make_chip(model, hw)
    assert model.hardware_mode == "phase"  # the best mapping trains L2 in the chip's phases from here
    states = probe_states(env_id, seed=0, n=20)
    callback = HybridPipelineCallback(
        chip, hw, at_step=pretrain, env_id=env_id, states=states, pretrained_path=tmp_path / "pre.zip",
        episodes=1,
    )  # fmt: skip
    model.learn(total, callback=callback)
    stages = callback.stages
    assert stages.mapped_at_step == 300 and model.num_timesteps == 500
    assert model.hardware_mode == "static" and model.backend is chip  # fine-tuned on the chip
    assert stages.pre_mapping_actions.shape == (20, 1) and len(stages.before_mapping["lengths"]) == 1
    assert (tmp_path / "pre.zip").is_file() and (tmp_path / "hybrid_stages.json").is_file()
    pre = PhotonicSNNTD3.load(tmp_path / "pre.zip")
    np.testing.assert_allclose(
        pre.predict(states, deterministic=True)[0], stages.pre_mapping_actions, atol=1e-6
    )
    assert callback.result.cosine > 0.5 and callback.result.n_measurements > 0


def test_the_pipeline_callback_evaluates_as_many_episodes_as_the_zoo_by_default(tmp_path):
    """From Python, the stages' rewards come from as many episodes as rl_zoo3's own default evaluation
    (the train command passes its ``--eval-episodes``)."""
    import inspect

    from rl_zoo3.exp_manager import ExperimentManager

    from sb3_photonic_snn.photonics import SimulatedChip

    zoo = inspect.signature(ExperimentManager.__init__).parameters["n_eval_episodes"].default
    chip, states = SimulatedChip("paper", 4, "ideal"), probe_states("Pendulum-v1", seed=0, n=4)
    callback = HybridPipelineCallback(chip, HardwareConfig(), 10, "Pendulum-v1", states, tmp_path / "p.zip")
    assert callback.episodes == zoo == 5


@pytest.mark.heavy
def test_the_hardware_metrics_states_are_the_same_in_every_process(tmp_path):
    import subprocess
    import sys

    import gymnasium as gym

    from sb3_photonic_snn.pipeline.hybrid import probe_states

    here = probe_states("Pendulum-v1", 3, 30)
    code = "import numpy as np, sys; from sb3_photonic_snn.pipeline.hybrid import probe_states; "
    code += "np.save(sys.argv[1], probe_states('Pendulum-v1', 3, 30))"
    subprocess.run([sys.executable, "-c", code, str(tmp_path / "s.npy")], check=True, timeout=120)
    np.testing.assert_array_equal(np.load(tmp_path / "s.npy"), here)  # a summary's probe_seed re-makes them
    first, _ = gym.make("Pendulum-v1").reset(seed=2003)
    np.testing.assert_array_equal(here[0], first)  # the walk starts where the env's seed puts it
    assert len({tuple(s) for s in here}) == 30  # and moves: a random action each step
    assert not np.array_equal(probe_states("Pendulum-v1", 4, 30), here)


def test_the_split_keeps_at_least_one_pretraining_step_unless_the_run_continues_a_trained_model():
    hw = HardwareConfig.parse({"finetune_steps": 200})
    assert split_steps(500, hw) == (300, 200)
    assert split_steps(200, hw, resumed=True) == (0, 200)  # -i: the loaded model is mapped at once
    with pytest.raises(ConfigError, match=r"finetune_steps \(200\) must be below the run's 200 steps"):
        split_steps(200, hw)
    with pytest.raises(ConfigError, match=r"must be at most the run's 150 steps"):
        split_steps(150, hw, resumed=True)
    assert split_steps(500, HardwareConfig.parse({"map_step": 350})) == (350, 150)


def test_the_chip_factory_puts_a_layer_on_tiles_when_a_tile_size_is_set():
    model = spiking()
    settings = {"finetune_steps": 10, "mapping": "paper"}
    one = make_chip(model, HardwareConfig.parse(settings))
    assert type(one) is SimulatedChip and (one.n_outputs, one.n_inputs) == (8, 8)
    tiled = make_chip(model, HardwareConfig.parse({**settings, "tile_size": 4}))
    assert isinstance(tiled, TiledChip) and tiled.tile_n == 4 and tiled.grid == (2, 2)


@pytest.mark.heavy
def test_the_callback_maps_every_layer_on_its_own_chips_on_the_stagger_with_the_blocks_settings(
    tmp_path, monkeypatch
):
    """``layers: all`` with a stagger: L1, L2 and the output layer mapped 20 steps apart, each other
    layer on its own chips (:func:`make_layer_chip`'s), every tile's characterized table fitted from the
    model (tiled phase layers give no phase start), and a data probe of the block's ``probe_states``
    replay states."""
    from sb3_photonic_snn.chip_slots import ChipSlot
    from sb3_photonic_snn.pipeline.chips import LAYER_SEED_STEP

    calibration = {"iterations": 5, "probe": "data", "probe_states": 12}
    hw = HardwareConfig.parse(
        {"finetune_steps": 100, "layers": "all", "layer_stagger": 20, "tile_size": 4,
         "calibration": calibration}
    )  # fmt: skip
    model = spiking(time_steps=2, learning_starts=50)
    drawn = []
    replay_inputs = ChipSlot.replay_inputs
    monkeypatch.setattr(ChipSlot, "replay_inputs", lambda slot, n: drawn.append(n) or replay_inputs(slot, n))
    callback = HybridPipelineCallback(
        make_chip(model, hw), hw, at_step=200, env_id="Pendulum-v1", states=probe_states("Pendulum-v1", 0, 4),
        pretrained_path=tmp_path / "pre.zip", episodes=1,
    )  # fmt: skip
    model.learn(260, callback=callback)
    steps = {name: r["mapped_at_step"] for name, r in callback.stages.other_layers.items()}
    assert steps == {"L1": 200, "L3": 240} and callback.stages.mzi_mapped_at_step == 220
    later = [callback.stages.other_layers["L3"]["after_mapping"], callback.stages.mzi_after_mapping]
    assert [len(r["lengths"]) for r in later] == [
        1,
        1,
    ]  # each later mapping's reward, the callback's episodes
    for layer, tiles in ((0, 2), (2, 2)):  # L1 8x3 and the output layer 1x8 on tiles of 4
        chips = model.hardware.slot(layer).backend.describe()["chips"]
        first = hw.chip_seed + LAYER_SEED_STEP * (layer + 1)  # the layer's own seeds, one per tile
        assert [c["seed"] for c in chips] == list(range(first, first + tiles))
    assert set(drawn) == {12} and len(drawn) >= 3  # each layer's data probe: the block's replay states


def test_hardware_aware_training_puts_every_layer_in_the_phases_of_its_tiles(capsys):
    from sb3_photonic_snn.mzi_layers import TiledPhaseLayer
    from sb3_photonic_snn.photonics.programming import cosine_similarity
    from sb3_photonic_snn.pipeline.hybrid import start_hardware_aware

    hw = HardwareConfig.parse({"finetune_steps": 10, "layers": "all", "tile_size": 4})  # best: aware
    model = spiking()
    actor = model.policy.actor
    software = [actor.software_layer(i).weight.detach().double().numpy() for i in range(3)]
    make_chip(model, hw)  # the MZI layer (L2) starts in its chip's phases here
    start_hardware_aware(model, hw)
    printed = capsys.readouterr().out
    for layer, grid in ((0, (2, 1)), (1, (2, 2)), (2, (1, 2))):  # 8x3, 8x8 and 1x8 on tiles of 4
        module = model.hardware.slot(layer).module()
        assert isinstance(module, TiledPhaseLayer) and module.layout.grid == grid
        weight = module.weight().detach().double().numpy()
        assert cosine_similarity(weight, software[layer]) > 0.9  # each tile's block projected
        assert f"L{layer + 1} on {grid[0] * grid[1]} tiles of 4" in printed


def test_the_chip_factory_takes_a_labs_driver_of_the_layers_size_and_refuses_what_cannot_work():
    import lab_driver

    driver = {"finetune_steps": 10, "backend": "lab_driver:make_chip", "mapping": "paper"}
    chip = make_chip(spiking(8), HardwareConfig.parse(driver))  # LabChip is 8 x 8
    assert chip is lab_driver.BUILT[-1]  # the driver's own object, not a copy or a simulation
    with pytest.raises(ConfigError, match=r"is 8x8 \(out x in\), but the actor's MZI layer is 4x4"):
        make_chip(spiking(4), HardwareConfig.parse(driver))
    with pytest.raises(ConfigError, match=r"has no topology, which hardware-aware training needs"):
        make_chip(spiking(8), HardwareConfig.parse({**driver, "hardware_aware": True}))
    ann = PhotonicSNNTD3("MlpPolicy", "Pendulum-v1", seed=0, policy_kwargs=dict(net_arch=[8, 8]))
    with pytest.raises(ConfigError, match=r"needs a spiking actor with a hidden-to-hidden layer"):
        make_chip(ann, HardwareConfig.parse({"finetune_steps": 10}))


def test_a_mapped_checkpoint_brings_back_its_runs_record_of_the_stages(tmp_path):
    from sb3_photonic_snn.pipeline.hybrid import STAGES_FILE, HybridStages, stages_of_mapped_checkpoint

    model = spiking(width=4, critic=8)
    model.save(tmp_path / "software.zip")
    assert stages_of_mapped_checkpoint(str(tmp_path / "software.zip")) is None  # not on a chip: None
    assert stages_of_mapped_checkpoint("") is None
    model.map_to_chip(SimulatedChip("paper", 4, "ideal"), install="static", init="model", iterations=5)
    model.save(tmp_path / "mapped.zip")
    with pytest.raises(ConfigError, match=rf"no {STAGES_FILE} .*continue it with --pipeline software"):
        stages_of_mapped_checkpoint(str(tmp_path / "mapped.zip"))
    record = HybridStages(before_mapping={"mean": 1.0}, mapped_at_step=300, probe_seed=7)
    record.pre_mapping_actions = np.array([[0.25], [-0.5]])
    record.save(tmp_path)
    back = stages_of_mapped_checkpoint(str(tmp_path / "mapped.zip"))
    assert (back.before_mapping, back.mapped_at_step, back.probe_seed) == ({"mean": 1.0}, 300, 7)
    np.testing.assert_array_equal(back.pre_mapping_actions, record.pre_mapping_actions)
    (tmp_path / STAGES_FILE).write_text("{not json")
    with pytest.raises(ConfigError, match=rf"cannot read .*{STAGES_FILE}"):
        stages_of_mapped_checkpoint(str(tmp_path / "mapped.zip"))
