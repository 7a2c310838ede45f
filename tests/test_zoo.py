"""Every shipped agent loads and acts as it did when it was saved: a refactor that breaks old zips
(module paths, the hardware state, the spiking forward) fails here.

Each ``zoo/**/reference_actions.npz`` holds states, the deterministic actions the agent gave on them
(chip path as installed) and its software-path actions, recorded with the code that trained it.
"""

from __future__ import annotations

import pathlib
import re

import numpy as np
import pytest

from sb3_photonic_snn import PhotonicSNNTD3

ZOO = pathlib.Path(__file__).resolve().parents[1] / "zoo"
REFERENCES = sorted(ZOO.rglob("reference_actions.npz"))


def test_the_zoo_has_reference_actions():
    assert len(REFERENCES) >= 1


@pytest.mark.parametrize("safe", [True, False], ids=["without-pickle", "sb3-loader"])
@pytest.mark.parametrize("reference", REFERENCES, ids=lambda p: str(p.parent.relative_to(ZOO)))
def test_zoo_agent_reproduces_its_stored_actions(reference, safe):
    """Both ways of loading: without unpickling (evaluate's and enjoy's default) and SB3's loader."""
    stored = np.load(reference, allow_pickle=False)
    model = PhotonicSNNTD3.load(reference.parent / str(stored["model"]), safe=safe)
    assert model.hardware_mode is not None  # the agents ship on the chip
    # float32 actions: CPUs with other SIMD widths sum in another order, so the last bits move (up to
    # 4.8e-7 on an AMD EPYC without AVX-512 against the machine that recorded them); a broken zip, a
    # changed forward or a flipped spike moves an action by orders of magnitude more
    exact = dict(rtol=0, atol=2e-6)
    np.testing.assert_allclose(
        model.predict(stored["states"], deterministic=True)[0], stored["actions"], **exact
    )
    with model.software_path():
        software = model.predict(stored["states"], deterministic=True)[0]
    np.testing.assert_allclose(software, stored["software_actions"], **exact)


def _preset_agents():
    """Agent folders named ENV_PRESET whose preset is an entry ``ENV:PRESET`` of our yaml."""
    from sb3_photonic_snn.cli.config import DEFAULT_YAML, read_yaml

    entries = read_yaml(DEFAULT_YAML, "test")
    pairs = []
    for folder in sorted(ZOO.glob("photonic_snn_td3/*_*/seed_*")):
        name = ":".join(folder.parent.name.rsplit("_", 1))
        if name in entries:
            pairs.append((folder, entries[name]))
    return pairs


@pytest.mark.parametrize("pair", _preset_agents(), ids=lambda p: str(p[0].relative_to(ZOO)))
def test_a_named_preset_trains_what_its_zoo_agents_ran(pair):
    """``--preset best`` (or ``paper``) must still be the run that made the shipped agents of that name:
    same hyperparameters and hardware block in every run of a resume chain, and as many steps in all."""
    import json

    import yaml

    folder, entry = pair
    ran = json.loads((folder / "summary.json").read_text())["steps"]  # the model's count: the whole chain
    assert ran == int(entry["n_timesteps"]) and ran >= 1_000_000  # both HalfCheetah presets: 1M or more
    drop = ("n_timesteps",)
    for link in [folder, *sorted(folder.glob("resumed_from/*"))]:
        config = yaml.safe_load((link / "config.yml").read_text())
        config["hardware"].setdefault("read_noise", False)  # runs from before the key fine-tuned exactly
        assert {k: v for k, v in config.items() if k not in drop} == {
            k: v for k, v in entry.items() if k not in drop
        }, link


LOCAL_PATH = re.compile(r"""(?:^|[\s"'`(=:,\[])(/(?:[\w.+-]+/)+[\w.+-]*)""")


def test_no_shipped_file_records_a_local_path():
    """The zoo moves with the repository: every recorded path is relative (``-i`` into ``resumed_from/``,
    the report's model beside it, commands under rl-zoo's ``logs/``)."""
    found = {}
    for path in sorted(ZOO.rglob("*")):
        if path.suffix in (".json", ".yml", ".txt", ".md") and path.is_file():
            hits = LOCAL_PATH.findall(path.read_text())
            if hits:
                found[str(path.relative_to(ZOO))] = hits[:2]
    assert not found


def test_the_figures_follow_a_shipped_agents_resume_chain_into_its_folder():
    from sb3_photonic_snn.cli.figures import resume_chain

    chains = sorted(ZOO.rglob("chain.json"))
    assert chains
    for chain in chains:
        folders = [folder.resolve() for folder, _ in resume_chain(chain.parent)]
        expected = [(chain.parent / "resumed_from" / str(k)).resolve() for k in range(len(folders) - 1)]
        assert folders == [*expected, chain.parent.resolve()], chain
