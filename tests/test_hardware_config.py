"""HardwareConfig (sb3_photonic_snn.pipeline.hardware_config): the one parse boundary of the hardware
block: defaults and the mapping presets, what a block gives winning over a preset, every key's domain at
its edge, the keys that rule each other out, the round trip, and the generated table of keys."""

import dataclasses

import pytest

from sb3_photonic_snn.cli.config import DEFAULT_YAML, read_yaml
from sb3_photonic_snn.pipeline import ConfigError, HardwareConfig
from sb3_photonic_snn.pipeline.hardware_config import keys_table

# the presets as docs/cli.md describes them, written out by hand
BEST = dict(hardware_aware=True, read_noise=True, calibration={"offsets": "characterize", "iterations": 500})
PAPER = dict(hardware_aware=False, read_noise=False, calibration={"init": "random", "iterations": 2000})


def _picked(config: HardwareConfig) -> dict:
    return {"hardware_aware": config.hardware_aware, "read_noise": config.read_noise,
            "calibration": dict(config.calibration)}  # fmt: skip


def test_the_mapping_presets_fill_in_what_the_block_leaves_out():
    assert _picked(HardwareConfig.parse({})) == BEST and HardwareConfig.parse({}).mapping == "best"
    assert _picked(HardwareConfig.parse(None)) == BEST
    assert _picked(HardwareConfig.parse({"calibration": None})) == BEST  # an empty calibration
    assert _picked(HardwareConfig.parse({"mapping": "paper"})) == PAPER
    assert HardwareConfig() == HardwareConfig.parse({})  # the bare object is the default block


def test_what_the_block_gives_wins_over_its_preset_one_calibration_key_at_a_time():
    given = {"iterations": 5, "init": "model"}
    mine = HardwareConfig.parse({"hardware_aware": False, "mode": "live", "calibration": given,
                                 "mapping": "best", "read_noise": False})  # fmt: skip
    calibration = {**BEST["calibration"], **given}
    assert (mine.hardware_aware, mine.read_noise, mine.mode) == (False, False, "live")
    assert dict(mine.calibration) == calibration
    paper = HardwareConfig.parse(
        {"mapping": "paper", "hardware_aware": True, "calibration": {"init": "model"}}
    )
    assert paper.hardware_aware is True and dict(paper.calibration) == {"init": "model", "iterations": 2000}
    assert _picked(HardwareConfig.parse({})) == BEST  # the presets themselves unchanged


def test_the_shipped_entries_read_noise_as_measured():
    entries = read_yaml(DEFAULT_YAML, "test")
    assert HardwareConfig.parse(entries["Pendulum-v1"]["hardware"]).read_noise is True
    for name in ("HalfCheetah-v4:paper", "HalfCheetah-v4:best", "HalfCheetah-v4"):
        assert HardwareConfig.parse(entries[name]["hardware"]).read_noise is False


# key, a value out of its domain, the edge value that is allowed
EDGES = [
    ("mapping", "fast", "paper"),
    ("topology", "mzi", "svd"),
    ("preset", "bad", "ideal"),
    ("chip_seed", -1, 0),
    ("chip_seed", 1.5, 2.0),
    ("finetune_steps", -1, 0),
    ("map_step", -1, 0),
    ("mode", "lve", "live"),
    ("hardware_aware", 1, False),
    ("read_noise", "yes", True),
    ("margin", -0.01, 0),
    ("margin", float("nan"), 0.5),
    ("live_reads", 0, 1),
    ("live_reads", True, 1),
    ("tile_size", 0, 1),
    ("reprogram", 0, True),
    ("reprogram_s", -1e-9, 0),
    ("layers", [], [0]),
    ("layers", "some", "all"),
    ("layers", [0.5], [-1]),
    ("layer_stagger", -1, 0),
    ("layers_topology", "ring", "svd"),
    ("backend", "no_colon", "my_lab:make_chip"),
    ("backend", 5, "grpc://localhost:50051"),
    ("calibration", 5, {}),
]


@pytest.mark.parametrize("key, bad, edge", EDGES, ids=[f"{k}={b!r}" for k, b, _ in EDGES])
def test_each_key_refuses_a_value_out_of_its_domain_and_takes_its_edge(key, bad, edge):
    extra = {} if key == "calibration" else {"calibration": {"init": "model"}}  # any hardware_aware
    if key == "tile_size":
        extra["hardware_aware"] = False
    with pytest.raises(
        ConfigError, match=rf"^hardware\.{key} must be .*, got {bad!r} \(in test\)$".replace("[", r"\[")
    ):
        HardwareConfig.parse({key: bad}, "test")
    config = HardwareConfig.parse({key: edge, **extra}, "test")
    assert getattr(config, key) == (tuple(edge) if isinstance(edge, list) else edge) or key == "calibration"


def test_numbers_are_stored_as_their_types_and_the_round_trip_keeps_every_field():
    given = {"finetune_steps": 1e5, "chip_seed": 3.0, "margin": 1, "layers": [0, -1],
             "layer_stagger": 2e4, "live_reads": 4, "reprogram_s": 0, "mode": "live", "topology": "svd",
             "backend": None}  # fmt: skip
    config = HardwareConfig.parse(given)
    assert config.finetune_steps == 100_000 and type(config.finetune_steps) is int
    assert type(config.chip_seed) is int and type(config.layer_stagger) is int
    assert type(config.margin) is float and type(config.reprogram_s) is float
    assert config.layers == (0, -1)
    plain = config.as_dict()
    assert plain["layers"] == [0, -1] and type(plain["calibration"]) is dict
    assert set(plain) == HardwareConfig.keys()
    assert HardwareConfig.parse(plain) == config
    assert HardwareConfig.parse(config) is config  # already parsed: taken as it is


def test_replace_checks_the_changed_config_as_parse_does():
    config = HardwareConfig.parse({"mapping": "paper"})
    assert config.replace(chip_seed=7).chip_seed == 7 and config.replace(chip_seed=7).mapping == "paper"
    with pytest.raises(ConfigError, match=r"^hardware\.chip_seed must be"):
        config.replace(chip_seed=-7)


def test_the_config_is_frozen():
    with pytest.raises(dataclasses.FrozenInstanceError):
        HardwareConfig().mode = "live"
    with pytest.raises(TypeError):
        HardwareConfig().calibration["iterations"] = 1  # a read-only view


@pytest.mark.parametrize(
    "block, message",
    [
        ({"reprogram": True, "mode": "live"},
         "hardware.reprogram (one chip reprogrammed per tile) runs in static mode only (in test)"),
        ({"tile_size": 16, "backend": "lab:chip", "hardware_aware": False, "calibration": {"init": "model"}},
         "hardware.tile_size builds simulated tiles: it does not go with hardware.backend (in test)"),
        ({"layers": "all", "backend": "lab:chip"},
         "hardware.layers puts more layers on simulated chips: it does not go with hardware.backend "
         "(a lab's driver computes the MZI layer; in test)"),
    ],
    ids=["reprogram-live", "tiles-backend", "layers-backend"],
)  # fmt: skip
def test_keys_that_rule_each_other_out_are_refused_whole(block, message):
    with pytest.raises(ConfigError) as caught:
        HardwareConfig.parse(block, "test")
    assert str(caught.value) == message


def test_unknown_keys_a_block_that_is_no_mapping_and_bad_calibration_settings_are_named():
    with pytest.raises(ConfigError, match=r"^unknown hardware setting\(s\) \['bogus', 'tiles'\] in test$"):
        HardwareConfig.parse({"tiles": 16, "bogus": 1, "mode": "live"}, "test")
    with pytest.raises(ConfigError, match=r"^'hardware' must be a mapping in test$"):
        HardwareConfig.parse("live", "test")
    with pytest.raises(ConfigError, match=r"^hardware\.calibration in test: .*iterations"):
        HardwareConfig.parse({"calibration": {"iterations": 0}}, "test")
    with pytest.raises(ConfigError, match=r"^hardware\.calibration in test: unknown calibration setting"):
        HardwareConfig.parse({"calibration": {"iteration": 5}}, "test")


def test_the_table_of_keys_has_a_row_per_field_with_its_default():
    header, rule, *rows = keys_table().splitlines()
    assert header.count("|") == rule.count("|") == 4 and set(rule) == {"|", "-"}  # a markdown table
    names = [row.split("`")[1] for row in rows]
    assert names == [f.name for f in dataclasses.fields(HardwareConfig)]
    cells = {row.split("`")[1]: row.split(" | ")[1] for row in rows}
    assert cells["live_reads"] == "`1`" and cells["mode"] == "`static`" and cells["tile_size"] == "none"
    assert cells["reprogram"] == "`false`"
    assert cells["read_noise"] == cells["hardware_aware"] == cells["calibration"] == "from `mapping`"


def test_the_docs_hook_writes_the_table_where_a_page_asks_for_it(tmp_path):
    import importlib.util
    import types as pytypes
    from pathlib import Path

    spec = importlib.util.spec_from_file_location("hooks", Path(__file__).parents[1] / "docs" / "hooks.py")
    hooks = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(hooks)
    (tmp_path / "docs").mkdir()
    page = pytypes.SimpleNamespace(file=pytypes.SimpleNamespace(src_path="cli.md"))
    config = {"docs_dir": str(tmp_path / "docs"), "repo_url": "https://example.org/repo"}
    text = "before\n\n<!-- hardware-keys: made here -->\n\nafter\n"
    out = hooks.on_page_markdown(text, page, config, None)
    assert out == f"before\n\n{keys_table()}\n\n\nafter\n"
    assert hooks.on_page_markdown("no marker\n", page, config, None) == "no marker\n"


@pytest.mark.parametrize("env_id", ["HalfCheetah-v4", "Hopper-v4", "Walker2d-v4", "Ant-v4"])
def test_the_suite_preset_builds_its_actor_and_puts_l2_on_16_tiles(env_id):
    from sb3_photonic_snn import PhotonicSNNTD3
    from sb3_photonic_snn.cli.checks import check_entry
    from sb3_photonic_snn.cli.config import load_hyperparams

    entry, note = load_hyperparams(env_id, preset="suite")
    assert note.endswith(f"[{env_id}:suite]")
    check_entry(entry, "test")
    hw = HardwareConfig.parse(entry["hardware"])
    assert (hw.tile_size, hw.hardware_aware, hw.finetune_steps, hw.live_reads) == (16, False, 100_000, 4)
    model = PhotonicSNNTD3("SpikingMlpPolicy", env_id, policy_kwargs=entry["policy_kwargs"])
    actor = model.actor
    assert actor.obs_norm and type(actor.encoder).__name__ == "PopulationEncoder"
    assert model.critic.features_extractor.normalizer is actor.normalizer  # the critics normalized too
    assert model.proxy is None and actor.mzi_shape == (64, 64)


@pytest.mark.parametrize(
    ("preset", "layers", "share", "digital"),
    [("suite_all", ["L1", "L2", "L3"], 1.0, True), ("suite_l12", ["L1", "L2"], 27264 / 27648, False)],
)
def test_the_whole_actor_presets_map_their_layers_in_order_and_their_share_of_the_macs(
    preset, layers, share, digital
):
    from sb3_photonic_snn import PhotonicSNNTD3
    from sb3_photonic_snn.cli.checks import check_entry
    from sb3_photonic_snn.cli.config import load_hyperparams
    from sb3_photonic_snn.pipeline.hybrid import mapping_order

    entry, _ = load_hyperparams("Walker2d-v4", preset=preset)
    check_entry(entry, "test")
    hw = HardwareConfig.parse(entry["hardware"])
    assert (hw.finetune_steps, hw.layer_stagger) == (200_000, 75_000)
    assert hw.digital is digital  # with every layer on chips, the digital sides are what still learns
    model = PhotonicSNNTD3("SpikingMlpPolicy", "Walker2d-v4", policy_kwargs=entry["policy_kwargs"])
    order = [model.hardware.slot(i).name for i in mapping_order(model, hw)]
    assert order == layers
    macs = model.spiking_policy.actor.layer_macs()  # L1 64 x 170 once, L2 64 x 64 T = 4 times, L3 6 x 64 once
    assert macs == [64 * 170, 64 * 64 * 4, 6 * 64]
    on_chip = sum(macs[int(name[1:]) - 1] for name in layers)
    assert on_chip / sum(macs) == pytest.approx(share)


def test_the_model_flags_the_hardware_block_sets_are_its_keys_and_not_td3s():
    from sb3_photonic_snn.cli.config import TD3_KEYS
    from sb3_photonic_snn.pipeline.hardware_config import MODEL_FLAGS_OF
    from sb3_photonic_snn.safe_zip import MODEL_FLAGS

    assert MODEL_FLAGS_OF == {"margin": "threshold_margin", "live_reads": "live_reads"}
    assert set(MODEL_FLAGS_OF) <= {f.name for f in dataclasses.fields(HardwareConfig)}
    assert set(MODEL_FLAGS_OF.values()) <= set(MODEL_FLAGS)
    assert not set(MODEL_FLAGS_OF.values()) & TD3_KEYS  # an entry sets them in its hardware block
    assert {"fast", "chip_digital"} <= TD3_KEYS  # the other flags stay entry keys
