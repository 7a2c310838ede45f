"""Every shipped agent loads and acts as it did when it was saved: a refactor that breaks old zips
(module paths, the hardware state, the spiking forward) fails here.

Each ``zoo/**/reference_actions.npz`` holds states, the deterministic actions the agent gave on them
(chip path as installed) and its software-path actions, recorded with the code that trained it.
"""

from __future__ import annotations

import pathlib

import numpy as np
import pytest

from sb3_photonic_snn import PhotonicSNNTD3

ZOO = pathlib.Path(__file__).resolve().parents[1] / "zoo"
REFERENCES = sorted(ZOO.rglob("reference_actions.npz"))


def test_the_zoo_has_reference_actions():
    assert len(REFERENCES) >= 1


@pytest.mark.parametrize("reference", REFERENCES, ids=lambda p: str(p.parent.relative_to(ZOO)))
def test_zoo_agent_reproduces_its_stored_actions(reference):
    stored = np.load(reference, allow_pickle=False)
    model = PhotonicSNNTD3.load(reference.parent / str(stored["model"]))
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
