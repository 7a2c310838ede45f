"""The values of a hyperparameter entry checked before any work (sb3_photonic_snn.cli.checks.check_entry):
TD3's and the hardware block's domains at their edges, the settings that do not go together, and the layers
and stagger the entry's actor allows."""

from __future__ import annotations

import math

import pytest
from torch import nn

from sb3_photonic_snn.cli.checks import check_entry
from sb3_photonic_snn.cli.config import ConfigError, load_hyperparams, parse_value


def test_config_defaults_and_domains():
    assert parse_value("-3") == -3 and parse_value("-2.5e-3") == -2.5e-3
    for bad in ({"gamma": 0}, {"gamma": 1.5}, {"learning_rate": math.inf}, {"learning_rate": -1e-3}):
        with pytest.raises(ConfigError, match=next(iter(bad))):
            check_entry(bad, "test")
    check_entry({"gamma": 1.0, "learning_rate": 1e-3}, "test")  # the ends that are allowed


def test_check_entry_accepts_what_the_pipeline_runs_and_names_what_it_refuses():
    three = {"net_arch": {"pi": [16, 16, 16], "qf": [64, 64]}}  # four affine layers: 0 .. 3
    for fine in (
        {"hardware": {"margin": 0.1, "mode": "static"}},  # the threshold margin in static fine-tuning
        {"hardware": {"margin": 0.1}},  # the same: static is the default mode
        {"train_freq": [1, "episode"]},  # SB3's (frequency, unit) forms
        {"train_freq": [2, "step"]},
        {"hardware": {"backend": "grpc://host:1"}},  # a lab's chip for the MZI layer alone
        {"hardware": {"live_reads": 4}},  # the live chip averages 4 readouts per forward
        {"policy_kwargs": three, "hardware": {"layers": [3, -4]}},  # the output layer and L1 of this actor
        # only the MZI layer on a chip: nothing is mapped after it, so no stagger can run past fine-tuning
        {"hardware": {"layers": [1], "layer_stagger": 5000, "finetune_steps": 1000}},
    ):
        check_entry(fine, "test")
    for bad, message in (
        ({"batch_size": 2.5}, "batch_size must be a whole number >= 1, got 2.5"),
        ({"train_freq": [1, "hour"]}, "train_freq must be"),
        ({"hardware": {"live_reads": 0}}, "hardware.live_reads must be a whole number >= 1"),
        ({"policy_kwargs": three, "hardware": {"layers": [4]}}, "layer 4 is not a layer of this actor"),
        ({"fast": False, "hardware": {"margin": 0.1}}, "got mode 'static', fast False"),
        ({"hardware": {"margin": 0.1, "mode": "live"}}, "got mode 'live', fast True"),
        ({"hardware": {"layers": [0], "layer_stagger": 1000, "finetune_steps": 1000}}, "past the 1000"),
        ({"policy_kwargs": 3}, "policy_kwargs must be a mapping"),  # the key the entry holds, as written
    ):
        with pytest.raises(ConfigError) as caught:
            check_entry(bad, "test")
        assert message in str(caught.value)


def _refusal(entry: dict) -> str | None:
    """``check_entry``'s message for ``entry``, None when it accepts it."""
    try:
        check_entry(entry, "test")
    except ConfigError as err:
        return str(err)
    return None


def test_the_forms_rl_zoo_yaml_files_write_are_read_and_accepted(tmp_path):
    """rl-zoo's td3.yml writes counts as ``!!float 1e6`` (a plain ``1e6`` is a string to yaml 1.1), SB3's
    (n, unit) train_freq as a list, and the kwargs blocks as "dict(...)" strings or mappings."""
    path = tmp_path / "zoo.yml"
    path.write_text(
        "Env-v0:\n"
        "  n_timesteps: !!float 1e6\n"
        "  buffer_size: !!float 1e6\n"
        "  learning_rate: !!float 7.3e-4\n"
        "  train_freq: [1, 'episode']\n"
        "  gradient_steps: -1\n"
        "  noise_type: ornstein-uhlenbeck\n"
        "  noise_std: 0.5\n"
        '  policy_kwargs: "dict(net_arch=[400, 300], activation_fn=nn.ReLU)"\n'
        '  replay_buffer_kwargs: "dict(handle_timeout_termination=True)"\n'
        '  env_kwargs: "dict(g=9.81)"\n'
        "  monitor_kwargs: \"dict(info_keywords=('is_success',))\"\n"
        '  normalize: "dict(norm_obs=True, norm_reward=False)"\n'
        "Other-v0:\n"
        "  n_timesteps: 1e6\n"
        "  normalize: true\n"
        "  policy_kwargs: {net_arch: [8, 8, 8]}\n"
    )
    entry, _ = load_hyperparams("Env-v0", path)
    assert entry["n_timesteps"] == 1e6 and entry["train_freq"] == [1, "episode"]
    assert entry["policy_kwargs"] == {"net_arch": [400, 300], "activation_fn": nn.ReLU}
    assert entry["replay_buffer_kwargs"] == {"handle_timeout_termination": True}
    assert entry["env_kwargs"] == {"g": 9.81} and entry["monitor_kwargs"] == {
        "info_keywords": ("is_success",)
    }
    assert entry["normalize"] == {"norm_obs": True, "norm_reward": False}
    check_entry(entry, "test")
    other, _ = load_hyperparams("Other-v0", path)
    assert other["normalize"] is True and other["policy_kwargs"] == {"net_arch": [8, 8, 8]}
    assert "n_timesteps must be a whole number >= 1, got '1e6'" in _refusal(other)


def test_td3s_values_are_checked_at_their_bounds():
    """Each domain at its edge: the value on the boundary accepted, the one just past it refused; a bool
    is not a number, and a float with an integral value is a whole number (the zoo writes 1e6)."""
    fine = {
        "n_timesteps": [1, 1e6],
        "learning_rate": [1e-12, "lin_7.3e-4", "lin_1"],
        "gamma": [1, 1e-9],
        "tau": [1, 1e-9],
        "buffer_size": [1, 2.0],
        "learning_starts": [0],
        "batch_size": [1],
        "train_freq": [1, (1, "step"), [4, "episode"], (2.0, "step")],
        "gradient_steps": [1, -1],
        "policy_delay": [1],
        "target_policy_noise": [0, 0.2],
        "target_noise_clip": [0],
        "noise_std": [0, 0.5],
        "noise_type": [None, "none", "normal", "ornstein-uhlenbeck"],
        "policy": [
            "SpikingMlpPolicy",
            "SpikingMultiInputPolicy",
            "MlpPolicy",
            "MultiInputPolicy",
            "CnnPolicy",
        ],
    }
    bad = {
        "n_timesteps": [0, 2.5, True, "100", math.inf, math.nan],
        "learning_rate": [0, True, "lin_", "cos_1e-3", math.nan],
        "gamma": [0, 1.0001, True, -0.5],
        "tau": [0, 1.0001],
        "buffer_size": [0, False],
        "learning_starts": [-1, 0.5],
        "batch_size": [0],
        "train_freq": [
            0,
            True,
            1.5,
            (0, "step"),
            (1, "hour"),
            (1, "step", 1),
            [1],
            ("1", "step"),
            (True, "step"),
        ],
        "gradient_steps": [0, -2, 1.5, True],
        "policy_delay": [0],
        "target_policy_noise": [-0.01, math.inf],
        "target_noise_clip": [-1e-9],
        "noise_std": [-0.1, True],
        "noise_type": ["gaussian", "Normal"],
        "policy": ["TD3Policy"],
    }
    for key, values in fine.items():
        for value in values:
            assert _refusal({key: value}) is None, (key, value)
    for key, values in bad.items():
        for value in values:
            message = _refusal({key: value})
            assert message is not None and message.startswith(f"{key} must be "), (key, value)
            assert message.endswith(f"got {value!r} (in test)"), message


def test_the_hardware_blocks_values_are_checked_at_their_bounds():
    """As for TD3's: each hardware key at its edge, on the paper mapping (no hardware-aware training, so
    that tiles are allowed too)."""
    fine = {
        "topology": ["paper", "svd"],
        "preset": ["ideal", "typical", "paper"],
        "chip_seed": [0, 3.0],
        "map_step": [0],
        "finetune_steps": [0],
        "mode": ["static", "live"],
        "hardware_aware": [True, False],
        "read_noise": [True, False],
        "margin": [0, 0.25],
        "live_reads": [1],
        "tile_size": [1],
        "reprogram": [True, False],
        "reprogram_s": [0, 0.5],
        "layers": ["mzi", "all", [0], [-1, 2]],
        "layer_stagger": [0],
        "layers_topology": ["paper", "svd"],
        "backend": ["my_lab.chips:make_chip", "grpc://localhost:50051", "grpcs://lab.example.org:443"],
    }
    bad = {
        "topology": ["mesh"],
        "preset": ["Typical"],
        "chip_seed": [-1, True, 1.5],
        "map_step": [-1],
        "finetune_steps": [-1, 0.5],
        "mode": ["LIVE"],
        "hardware_aware": [1, "true"],
        "read_noise": [0],
        "margin": [-0.1, math.inf, True],
        "live_reads": [0, True, 1.5],
        "tile_size": [0, True],
        "reprogram": [1],
        "reprogram_s": [-1],
        "layers": [[], "ALL", [1.5], [True], (1,)],
        "layer_stagger": [-1, 0.5],
        "layers_topology": ["mesh"],
        "backend": [3, "nocolon", "http://host:1"],
    }
    for key, values in fine.items():
        for value in values:
            assert _refusal({"hardware": {"mapping": "paper", key: value}}) is None, (key, value)
    for key, values in bad.items():
        for value in values:
            message = _refusal({"hardware": {"mapping": "paper", key: value}})
            assert message is not None and message.startswith(f"hardware.{key} must be "), (key, value)
            assert message.endswith(f"got {value!r} (in test)"), message


def test_hardware_settings_that_do_not_go_together_are_refused_and_the_rest_accepted():
    for fine in (
        {"fast": True, "margin": 0.1},  # fast explicitly on
        {"margin": 0, "mode": "live"},  # a zero margin is no margin
        {"reprogram": True, "mode": "static"},
        {"reprogram": False, "mode": "live"},
        {"tile_size": 4, "mapping": "paper"},  # tiles without hardware-aware training
        {"tile_size": 4},  # best: hardware-aware training of every tile, each mapped from the model's fit
        {"tile_size": 4, "hardware_aware": False, "calibration": {"init": "model"}},
        {"layers": "mzi", "backend": "a:b"},
        # a phase start needs no init='model' for the characterized offset table
        {"mapping": "paper", "hardware_aware": True, "calibration": {"offsets": "characterize"}},
    ):
        top = {"fast": fine.pop("fast")} if "fast" in fine else {}
        assert _refusal({**top, "hardware": fine}) is None, fine
    for bad, words in (
        ({"reprogram": True, "mode": "live"}, "static mode only"),
        ({"layers": [1], "backend": "a:b"}, "does not go with hardware.backend"),
        ({"hardware_aware": False}, "needs init='model'"),  # best's characterized table, no phase start
    ):
        message = _refusal({"hardware": bad})
        assert message is not None and words in message and "test" in message, (bad, message)


def test_hardware_layers_index_the_actor_the_entry_builds():
    """An actor with h hidden layers has h + 1 affine layers: indices -(h + 1) .. h; its net_arch from
    policy_kwargs as a mapping or a string, a list (shared) or pi's; the spiking default 16x16 otherwise."""
    for kwargs, n in (
        (None, 3),
        ({"time_steps": 2}, 3),
        ("dict(net_arch=[8, 8, 8])", 4),
        ({"net_arch": {"pi": [8], "qf": [64, 64, 64]}}, 2),
        ("dict(net_arch=dict(pi=[8, 8, 8, 8], qf=[8]))", 5),
    ):
        for layer, fine in ((n - 1, True), (-n, True), (n, False), (-n - 1, False)):
            message = _refusal({"policy_kwargs": kwargs, "hardware": {"layers": [layer]}})
            assert (message is None) == fine, (kwargs, layer, message)
            assert fine or f"choose 0 (L1) .. {n - 1}" in message


def test_the_layer_stagger_must_map_the_last_layer_within_the_fine_tuning():
    """The k layers mapped after the MZI layer are done k * layer_stagger steps after it: refused from
    that many steps equal to finetune_steps on. The default actor has 3 layers; its MZI layer is 1."""

    def staggered(stagger, layers="all", **kwargs):
        hardware = {"layers": layers, "layer_stagger": stagger, "finetune_steps": 1000}
        return _refusal({"policy_kwargs": kwargs, "hardware": hardware})

    assert staggered(499) is None  # two layers after L2: 998 < 1000
    assert "maps the last layer 1000 steps after the MZI layer" in staggered(500)
    assert staggered(999, [0]) is None and staggered(1000, [0]) is not None  # one layer after it
    assert staggered(10**6, [1, -2]) is None  # both name the MZI layer itself: nothing after it
    assert staggered(999, [1], mzi_layer=0) is None and staggered(1000, [1], mzi_layer=0) is not None
    assert staggered(10**6, [0], mzi_layer=0) is None  # the chosen MZI layer alone
    unlimited = {"layers": "all", "layer_stagger": 10**6}  # no finetune_steps: nothing to run past
    assert _refusal({"hardware": unlimited}) is None
    assert _refusal({"hardware": {"layers": "all", "finetune_steps": 1}}) is None  # no stagger: all at once
