"""Damaged and crafted model files on every command that loads one: ``train -i`` says what is wrong and
leaves no run folder; ``evaluate`` (its model and its comparison model), ``enjoy`` and ``figures`` run
nothing from a crafted file unless ``--trust-pickle`` is given, and suggest that flag only where a whole
file cannot be described without pickle, never for a damaged one."""

from __future__ import annotations

import json
import shutil
import zipfile
from pathlib import Path

import pytest
from test_safe_load import _craft
from zips import rewrite

from sb3_photonic_snn import PhotonicSNNTD3
from sb3_photonic_snn.cli import enjoy, evaluate, figures, train

HINT = "--trust-pickle"


@pytest.fixture(scope="module")
def good(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("good")
    model = PhotonicSNNTD3(
        "SpikingMlpPolicy", "Pendulum-v1", learning_starts=20, seed=0,
        policy_kwargs=dict(time_steps=1, net_arch=dict(pi=[8, 8], qf=[16, 16])),
    )  # fmt: skip
    model.learn(40)
    model.save(folder / "good.zip")
    return folder / "good.zip"


def _damaged(good: Path, folder: Path) -> dict[str, Path]:
    """A file cut short, one that is no zip, one without SB3's policy entry, one with a corrupt entry."""
    raw = good.read_bytes()
    cut, junk = folder / "cut.zip", folder / "junk.zip"
    cut.write_bytes(raw[: len(raw) // 2])
    junk.write_bytes(b"not a zip at all")
    missing = rewrite(good, folder / "missing.zip", drop={"policy.pth"})
    corrupt = folder / "corrupt.zip"
    with zipfile.ZipFile(good) as z:
        info = z.getinfo("policy.pth")
        start = info.header_offset + 30 + len(info.filename) + len(info.extra)  # the entry's own bytes
    damaged = bytearray(raw)
    damaged[start + info.compress_size // 2] ^= 0xFF
    corrupt.write_bytes(bytes(damaged))
    return {"cut": cut, "junk": junk, "missing": missing, "corrupt": corrupt}


@pytest.mark.parametrize(
    "kind, says",
    [("cut", "does not end with its zip directory"), ("junk", "does not end with its zip directory"),
     ("missing", "no policy.pth entry"), ("corrupt", "its entry policy.pth is corrupt")],
)  # fmt: skip
def test_train_on_a_damaged_zip_says_what_is_wrong_and_makes_no_run_folder(
    good, tmp_path, capsys, kind, says
):
    path = _damaged(good, tmp_path)[kind]
    logs = tmp_path / "logs"
    code = train.main(
        ["--env", "Pendulum-v1", "-i", str(path), "-n", "50", "-f", str(logs), "--verbose", "0"]
    )
    err = capsys.readouterr().err
    assert code == 2 and f"error: -i {path}: not a readable model zip" in err and says in err
    assert not logs.exists()  # nothing for enjoy to pick up later


def test_a_damaged_zip_never_suggests_trust_pickle_and_an_undescribed_one_does(good, tmp_path, capsys):
    damaged = _damaged(good, tmp_path)
    for path in damaged.values():
        assert evaluate.main(["--model", str(path), "--out", str(tmp_path / "r")]) == 2
        err = capsys.readouterr().err
        assert "not a readable model zip" in err and HINT not in err
        assert enjoy.main(["--env", "Pendulum-v1", "--model", str(path), "--no-render", "-n", "5"]) == 2
        err = capsys.readouterr().err
        assert "not a readable model zip" in err and HINT not in err
    bare = rewrite(good, tmp_path / "bare.zip", drop={"sb3_photonic_snn/model.json"})  # whole, no description
    assert evaluate.main(["--model", str(bare), "--out", str(tmp_path / "r")]) == 2
    assert HINT in capsys.readouterr().err
    assert enjoy.main(["--env", "Pendulum-v1", "--model", str(bare), "--no-render", "-n", "5"]) == 2
    assert HINT in capsys.readouterr().err


def test_every_command_that_loads_a_model_runs_nothing_from_a_crafted_one(good, tmp_path):
    marker = tmp_path / "payload-ran"
    crafted = tmp_path / "crafted.zip"
    _craft(good, crafted, marker)
    assert evaluate.main(["--model", str(crafted), "--episodes", "1", "--states", "20",
                          "--out", str(tmp_path / "r1")]) == 0  # fmt: skip
    assert evaluate.main(["--model", str(good), "--compare", str(crafted), "--episodes", "1",
                          "--states", "20", "--out", str(tmp_path / "r2")]) == 0  # fmt: skip
    assert enjoy.main(["--env", "Pendulum-v1", "--model", str(crafted), "--no-render", "-n", "5"]) == 0
    run = tmp_path / "run"
    run.mkdir()
    shutil.copy(crafted, run / "Pendulum-v1.zip")
    (run / "summary.json").write_text(json.dumps({"pipeline": "hybrid", "env": "Pendulum-v1"}))
    figures.main(["--run", str(run), "--states", "20"])  # fails later (no monitor files): after loading
    assert not marker.exists()
    with pytest.raises(Exception):  # noqa: B017 - whatever SB3 raises once the payload has run
        PhotonicSNNTD3.load(crafted)  # the unpickling loader: the payload is real
    assert marker.exists()
