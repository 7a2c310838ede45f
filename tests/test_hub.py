"""``python -m sb3_photonic_snn.hub``, offline: a local folder stands in for the Hugging Face Hub.  A
shipped agent pushed and pulled back loads without pickle and gives the actions it was saved with."""

from __future__ import annotations

import pathlib
import shutil

import numpy as np
import pytest

from sb3_photonic_snn import PhotonicSNNTD3
from sb3_photonic_snn.cli import hub
from sb3_photonic_snn.cli.config import ConfigError

AGENT = pathlib.Path(__file__).resolve().parents[1] / "zoo" / "photonic_snn_td3" / "Pendulum-v1_best"


class LocalHub:
    """``HfApi``'s create_repo and upload_folder, and ``snapshot_download``, on a local folder."""

    def __init__(self, root: pathlib.Path) -> None:
        self.root = root

    def create_repo(self, repo_id: str, exist_ok: bool = False) -> str:
        (self.root / repo_id).mkdir(parents=True, exist_ok=exist_ok)
        return f"local://{repo_id}"

    def upload_folder(self, folder_path: str, repo_id: str, commit_message: str = "") -> None:
        shutil.copytree(folder_path, self.root / repo_id, dirs_exist_ok=True)

    def snapshot_download(self, repo_id: str, local_dir: str) -> str:
        shutil.copytree(self.root / repo_id, local_dir, dirs_exist_ok=True)
        return local_dir


def test_a_pushed_agent_pulls_back_loads_without_pickle_and_acts_as_saved(tmp_path, monkeypatch):
    store = LocalHub(tmp_path / "hub")
    seed = AGENT / "seed_0"
    assert hub.push(seed, "lab/pendulum-best", api=store) == "local://lab/pendulum-best"
    repo = tmp_path / "hub" / "lab" / "pendulum-best"
    assert (repo / "README.md").read_text() == (AGENT / "README.md").read_text()  # the model card
    assert (repo / "report" / "report.md").is_file() and (repo / "calibration").is_dir()
    assert not (repo / "resumed_from").exists() and not list(repo.glob("*.pkl"))

    import pickle

    def refuse(*args, **kwargs):
        raise AssertionError("the pull unpickled something")

    monkeypatch.setattr(pickle, "loads", refuse)
    monkeypatch.setattr(pickle, "load", refuse)
    path = hub.pull("lab/pendulum-best", tmp_path / "got", download=store.snapshot_download)
    monkeypatch.undo()
    stored = np.load(seed / "reference_actions.npz", allow_pickle=False)
    model = PhotonicSNNTD3.load(path, safe=True)
    np.testing.assert_allclose(model.predict(stored["states"], deterministic=True)[0], stored["actions"],
                               atol=1e-6)  # fmt: skip


def test_push_refuses_a_folder_without_a_model(tmp_path):
    with pytest.raises(ConfigError, match="holds no model zip"):
        hub.push(tmp_path, "lab/none", api=LocalHub(tmp_path / "hub"))
