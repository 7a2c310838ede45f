"""The command line's hyperparameter files (sb3_photonic_snn.cli.config): the rl-zoo style yaml reader,
its entries and presets, the keys an entry may hold, and the ``-params`` values parsed as literals, never
evaluated."""

from __future__ import annotations

import pytest
import yaml
from torch import nn

from sb3_photonic_snn.cli.config import (
    DEFAULT_YAML,
    ConfigError,
    load_hyperparams,
    parse_dict_string,
    parse_kwargs,
    parse_value,
    read_yaml,
)


def test_the_yaml_reader_keeps_each_entry_and_names_each_problem(tmp_path):
    raw = yaml.safe_load(DEFAULT_YAML.read_text())["HalfCheetah-v4:best"]  # the file itself, no parser
    entry, note = load_hyperparams("HalfCheetah-v4", preset="best")
    assert entry["policy_kwargs"] == raw["policy_kwargs"] and "HalfCheetah-v4:best" in note
    assert parse_kwargs(["a:3", "b:dict(c=1.5, d=nn.Tanh)"], "--env-kwargs") == {
        "a": 3,
        "b": {"c": 1.5, "d": nn.Tanh},
    }
    with pytest.raises(ConfigError, match=r"unsupported expression 'os\.system'"):
        parse_value("dict(f=os.system)")
    with pytest.raises(ConfigError) as caught:
        load_hyperparams("HalfCheetah-v4", preset="fastest")
    assert "no preset 'fastest'" in str(caught.value) and "'best'" in str(caught.value)  # the known ones
    only_default = tmp_path / "d.yml"
    only_default.write_text("default:\n  learning_starts: 5\n")
    entry, note = load_hyperparams("Hopper-v4", only_default)
    assert entry["learning_starts"] == 5 and "'default' entry" in note
    listed = tmp_path / "l.yml"
    listed.write_text("- 1\n- 2\n")
    with pytest.raises(ConfigError, match="expected a mapping of env ids"):
        load_hyperparams("Hopper-v4", listed)
    # a brace dict (as -params "policy_kwargs.net_arch:{...}" gives) and its errors, which quote the text
    assert parse_value("{'pi': [64, 64], 'qf': (8,)}") == {"pi": [64, 64], "qf": (8,)}
    with pytest.raises(ConfigError, match=r"unsupported expression 'f\(\)' in \"\{'pi': f\(\)\}\""):
        parse_value("{'pi': f()}")
    # normalize (VecNormalize) may be a bool, other dict keys may not
    assert parse_dict_string("normalize", True) is True and parse_dict_string("normalize", "False") is False
    with pytest.raises(ConfigError, match="policy_kwargs must be a mapping or a dict"):
        parse_dict_string("policy_kwargs", True)
    with pytest.raises(ConfigError, match=r"hyperparameters file not found: .*absent\.yml"):
        read_yaml(tmp_path / "absent.yml", "hyperparameters file")


def test_params_values_parse_as_rl_zoos_store_dict_evaluates_them():
    """The reference: rl_zoo3's own ``-params`` action (``StoreDict``, which ``eval``s each value in a
    namespace holding ``nn``), on every Python-literal form both accept; ``repr`` tells 1 from 1.0 and True,
    and a tuple from a list."""
    import argparse

    from rl_zoo3.utils import StoreDict

    items = [
        "a:3",
        "b:-2.5e-3",
        "c:+4",
        "d:True",
        "e:False",
        "f:None",
        "g:[1, 2.5, 'x']",
        "h:(1, 'episode')",
        "i:dict(net_arch=dict(pi=[64, 64], qf=[400, 300]), activation_fn=nn.ReLU)",
        "j:{'pi': [8], 'qf': (8,)}",
        "k:nn.Tanh",
        "l:nn.ELU",
        "m:nn.LeakyReLU",
        "n:1e6",
        "o:-1",
        "p:[]",
        "q:dict()",
        "r:dict(x='a:b')",  # a colon in the value: only the first one splits
        "s: 7",  # the space the shell keeps after the colon
        "t:'lin_0.5'",
        "u:-(-3)",
        "v:[True, None, 0.0]",
    ]
    parser = argparse.ArgumentParser()
    parser.add_argument("-params", nargs="+", action=StoreDict)
    zoo = parser.parse_args(["-params", *items]).params
    ours = parse_kwargs(items, "-params")
    assert list(ours) == list(zoo)
    for key in zoo:
        assert repr(ours[key]) == repr(zoo[key]), key


def test_params_values_the_zoo_would_not_evaluate_are_read_as_yaml_or_kept_as_words():
    # yaml's words, in any case (the zoo's eval fails on them), and Python's None
    for text, value in (("true", True), ("TRUE", True), ("False", False), ("null", None), ("Null", None)):
        assert parse_value(text) is value, text
    assert parse_value("None") is None
    # a bare word, a schedule (the zoo's lin_<value>), a driver's import path and a chip server stay strings
    for word in (
        "ideal",
        "yes",
        "lin_1e-3",
        "lin_0.001",
        "LIN_7.3E-4",
        "my_lab.chips:make_chip",
        "grpc://localhost:50051",
        "grpcs://lab.example.org:443",
        "grpc://[::1]:50051",
    ):
        assert parse_value(f" {word} ") == word, word
    for bad in (
        "b'x'",
        "1j",
        "...",
        "1 + 2",
        "f(1)",
        "dict([(1, 2)])",
        "torch.nn.ReLU",
        "-'a'",
        "(1, os)",
        "os.dict(a=1)",
    ):
        with pytest.raises(ConfigError, match="unsupported expression"):
            parse_value(bad)
    with pytest.raises(ConfigError, match=r"cannot parse '\[1,'"):
        parse_value("[1,")


def test_unpacked_dicts_are_refused_not_dropped():
    """The zoo's eval would merge ``**{...}``; the literal parser cannot, so it must say so (it used to drop
    the unpacked keys in ``dict(...)`` without a word, and to fail with an AttributeError in ``{...}``)."""
    for text in ("dict(a=1, **{'b': 2})", "dict(**{'b': 2})", "{'a': 1, **{'b': 2}}"):
        with pytest.raises(ConfigError, match="unsupported expression"):
            parse_value(text)


def test_an_entry_holds_td3s_arguments_the_zoos_keys_and_the_hardware_block():
    from sb3_photonic_snn.cli.config import validate

    td3 = [  # TD3.__init__'s arguments that a yaml entry sets (SB3's docs)
        "policy", "learning_rate", "buffer_size", "learning_starts", "batch_size", "tau", "gamma",
        "train_freq", "gradient_steps", "action_noise", "replay_buffer_class", "replay_buffer_kwargs",
        "optimize_memory_usage", "policy_delay", "target_policy_noise", "target_noise_clip",
        "stats_window_size", "policy_kwargs",
    ]  # fmt: skip
    zoo = ["n_timesteps", "noise_type", "noise_std", "n_envs", "normalize", "env_wrapper", "vec_env_wrapper"]
    zoo += ["frame_stack", "callback", "monitor_kwargs", "env_kwargs"]
    ours = ["hardware", "fast", "train_with_read_noise"]  # the model's flags
    hardware = ["topology", "preset", "chip_seed", "map_step", "finetune_steps", "mode", "hardware_aware"]
    hardware += ["read_noise", "margin", "live_reads", "tile_size", "reprogram", "reprogram_s", "layers"]
    hardware += ["layer_stagger", "layers_topology", "backend", "mapping", "calibration"]
    validate({key: None for key in td3 + zoo + ours} | {"hardware": dict.fromkeys(hardware)}, "test")
    validate({"hardware": None}, "test")  # an empty block
    # what the command line's flags set, and the model flags that live in the hardware block, are refused
    for key in ("env", "verbose", "seed", "device", "_init_setup_model", "tensorboard_log", "self"):
        with pytest.raises(ConfigError, match=rf"unknown hyperparameter\(s\) \['{key}'\] in test"):
            validate({key: 1, "gamma": 0.9}, "test")
    for key in ("threshold_margin", "live_reads"):
        with pytest.raises(ConfigError, match=rf"\['{key}'\]"):
            validate({key: 1}, "test")
    with pytest.raises(ConfigError, match=r"unknown hardware setting\(s\) \['bogus'\] in test"):
        validate({"hardware": {"mode": "live", "bogus": 1}}, "test")
    with pytest.raises(ConfigError, match="'hardware' must be a mapping in test"):
        validate({"hardware": "live"}, "test")


def test_the_yaml_reader_finds_each_entry_and_preset(tmp_path):
    path = tmp_path / "h.yaml"  # .yaml as well as .yml
    path.write_text(
        "A: {gamma: 0.1}\n'A:x': {gamma: 0.2}\n'A:y': {gamma: 0.3}\n'B:z': {gamma: 0.4}\n"
        "default: {gamma: 0.5}\n"
    )
    for env, preset, gamma, key in (("A", None, 0.1, "A"), ("A", "x", 0.2, "A:x"), ("B", "z", 0.4, "B:z")):
        entry, note = load_hyperparams(env, path, preset)
        assert entry == {"gamma": gamma, "policy_kwargs": {}} and f"h.yaml[{key}]" in note
    entry, note = load_hyperparams("C", str(path))  # a str path too
    assert entry["gamma"] == 0.5 and "C is not in h.yaml" in note
    with pytest.raises(ConfigError, match=r"no preset 'w' for A.*\['x', 'y'\]$"):
        load_hyperparams("A", path, "w")  # A's own presets only (not B's z)
    with pytest.raises(ConfigError, match=r"no preset 'x' for C.*: none"):
        load_hyperparams("C", path, "x")  # a named preset never falls back to the default entry
    path.write_text("A: {gamma: 0.1}\nB: 3\n")
    with pytest.raises(ConfigError, match=r"C is not in .*no 'default' entry"):
        load_hyperparams("C", path)
    with pytest.raises(ConfigError, match="the entry for B is not a mapping"):
        load_hyperparams("B", path)
    path.write_text("A: {gamma: 0.1, verbose: 1}\n")
    with pytest.raises(ConfigError, match=r"unknown hyperparameter\(s\) \['verbose'\] in .*h\.yaml"):
        load_hyperparams("A", path)
    path.write_text("A: {gamma: [0.1\n")
    with pytest.raises(yaml.YAMLError) as raw:
        yaml.safe_load(path.read_text())
    with pytest.raises(ConfigError, match=r"malformed yaml in .*h\.yaml") as caught:
        load_hyperparams("A", path)
    first = str(raw.value).splitlines()[0]  # one line: the first of yaml's own message
    assert str(caught.value).endswith(f": {first}") and "\n" not in str(caught.value)
    (tmp_path / "h.py").write_text("A = {}\n")
    with pytest.raises(ConfigError, match=r"h\.py: hyperparameters come from a \.yml file"):
        load_hyperparams("A", tmp_path / "h.py")
    with pytest.raises(ConfigError, match="not found"):
        read_yaml(tmp_path, "a folder")  # a folder is not a file
    # no path: the shipped file
    entry, note = load_hyperparams("Pendulum-v1")
    assert note == f"hyperparameters: {DEFAULT_YAML.name}[Pendulum-v1]" and entry["gamma"] == 0.98
