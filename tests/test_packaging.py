"""What a user installs and cites: one version everywhere (--version on every command, the installed
metadata, the citation, the changelog), py.typed shipped, the licence named alike in every place."""

import importlib
import importlib.metadata
import importlib.resources
from pathlib import Path

import pytest
import yaml

import sb3_photonic_snn

tomllib = pytest.importorskip("tomllib")  # Python 3.11's; the install allows 3.10

ROOT = Path(__file__).resolve().parents[1]
COMMANDS = ["train", "evaluate", "calibrate", "figures", "enjoy", "sweep", "chip_server", "hub"]


@pytest.mark.parametrize("command", COMMANDS)
def test_every_command_prints_the_package_version_and_exits_zero(command, capsys):
    main = importlib.import_module(f"sb3_photonic_snn.cli.{command}").main
    with pytest.raises(SystemExit) as caught:
        main(["--version"])
    assert caught.value.code == 0
    out = capsys.readouterr().out
    sb3 = importlib.metadata.version("stable-baselines3")
    assert out.startswith(f"sb3_photonic_snn {sb3_photonic_snn.__version__} (stable-baselines3 {sb3}, torch ")


def test_the_version_is_written_once_and_the_install_reports_it():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert "version" not in project and "version" in project["dynamic"]
    assert importlib.metadata.version("sb3_photonic_snn") == sb3_photonic_snn.__version__


def test_the_package_ships_py_typed():
    assert (importlib.resources.files("sb3_photonic_snn") / "py.typed").is_file()
    data = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]
    assert "py.typed" in data["sb3_photonic_snn"]


def test_the_citation_names_this_version_the_licence_and_the_paper_the_readme_opens_with():
    cff = yaml.safe_load((ROOT / "CITATION.cff").read_text())
    assert cff["cff-version"] == "1.2.0" and cff["type"] == "software"
    assert cff["version"] == sb3_photonic_snn.__version__
    licence = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["license"]["text"]
    assert cff["license"] == licence
    assert (ROOT / "LICENSE").read_text().splitlines()[0] == f"{licence} License"
    paper = cff["references"][0]
    assert paper["type"] == "article" and [a["family-names"] for a in paper["authors"]][:3] == [
        "Yu", "Xiang", "Xie",
    ]  # fmt: skip
    opening = " ".join(" ".join((ROOT / "README.md").read_text().split("\n\n")[:2]).split())
    assert paper["title"].strip() in opening


def test_the_changelog_has_an_unreleased_section_and_one_for_this_version():
    headings = [line for line in (ROOT / "CHANGELOG.md").read_text().splitlines() if line.startswith("## ")]
    assert headings[0] == "## [Unreleased]"
    assert any(h.startswith(f"## [{sb3_photonic_snn.__version__}] - ") for h in headings)
