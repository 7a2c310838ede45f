"""``tools/zoo.py``: a resumed run ships with the runs it continues, and the table counts the whole chain."""

from __future__ import annotations

import importlib.util
import json
import pathlib

import yaml

TOOL = pathlib.Path(__file__).resolve().parents[1] / "tools" / "zoo.py"


def _zoo_tool():
    spec = importlib.util.spec_from_file_location("zoo_tool", TOOL)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _run(folder: pathlib.Path, command: str, trained_agent: str | None, episodes: list[tuple[int, float]]):
    """A run folder in the zoo layout: ENV/{args,config}.yml, ENV/command.txt and a monitor of
    (length, end time) episodes with return 1."""
    (folder / "HalfCheetah-v4").mkdir(parents=True)
    (folder / "HalfCheetah-v4" / "args.yml").write_text(yaml.safe_dump({"trained_agent": trained_agent}))
    (folder / "HalfCheetah-v4" / "config.yml").write_text(yaml.safe_dump({"n_timesteps": 5000}))
    (folder / "HalfCheetah-v4" / "command.txt").write_text(command + "\n")
    rows = "".join(f"1.0,{length},{t}\n" for length, t in episodes)
    (folder / "0.monitor.csv").write_text('#{"t_start": 0.0, "env_id": "HalfCheetah-v4"}\nr,l,t\n' + rows)


def test_a_resumed_run_ships_the_run_it_continues_up_to_its_checkpoint(tmp_path):
    zoo = _zoo_tool()
    first, resumed, dest = tmp_path / "first", tmp_path / "resumed", tmp_path / "agent"
    _run(first, "train -n 5000", None, [(1000, 10.0), (1000, 20.5), (1000, 30.0), (1000, 41.0)])
    _run(resumed, "train -i ckpt -n 2000", str(first / "rl_model_3000_steps.zip"), [(1000, 12.0)])
    dest.mkdir()
    zoo._copy_chain(resumed, dest)
    links = json.loads((dest / "chain.json").read_text())
    # one earlier run; its episodes ending by the checkpoint's step 3000 took 30 s
    assert links == [{"folder": str(first), "until_step": 3000, "command": "train -n 5000", "wall_s": 30.0}]
    assert (dest / "resumed_from" / "0" / "command.txt").read_text() == "train -n 5000\n"
    assert (dest / "resumed_from" / "0" / "0.monitor.csv").is_file()


def test_a_run_that_was_not_resumed_has_no_chain(tmp_path):
    zoo = _zoo_tool()
    _run(tmp_path / "run", "train", None, [(1000, 10.0)])
    zoo._copy_chain(tmp_path / "run", tmp_path)
    assert not (tmp_path / "chain.json").exists() and not (tmp_path / "resumed_from").exists()


def test_the_table_row_of_a_resumed_agent_starts_at_its_first_command_and_counts_all_its_wall(
    tmp_path, monkeypatch
):
    zoo = _zoo_tool()
    seed = tmp_path / "HalfCheetah-v4_best" / "seed_0"
    (seed / "report").mkdir(parents=True)
    summary = {"env": "HalfCheetah-v4", "steps": 5000, "mapped_at_step": 4000, "wall_s": 1800.0}
    summary |= {"rewards": {"software_before_mapping": {"mean": 10.0}}, "calibration_cosine": 0.99}
    (seed / "summary.json").write_text(json.dumps(summary))
    report = {
        "hardware": {"live": {"reward": {"episodes": [9.0, 11.0]}}},
        "hardware_vs_twin": {"mean_pct": 1.0},
    }
    (seed / "report" / "report.json").write_text(json.dumps(report))
    (seed / "command.txt").write_text("train -i ckpt -n 2000\n")
    (seed / "config.yml").write_text(yaml.safe_dump({"policy_kwargs": {"time_steps": 4}}))
    (seed / "chain.json").write_text(json.dumps([{"command": "train -n 5000", "wall_s": 5400.0}]))
    monkeypatch.setattr(zoo, "ZOO", tmp_path)
    (row,) = zoo._agent_rows()
    assert "| 2.00 h | `train -n 5000` |" in row  # 1800 s + 5400 s
    assert "**10 +- 1** (1 seed x 2)" in row
    assert "| one 16x16 (typical paper) |" in row  # the default actor's L2 on one chip


def test_the_chips_column_counts_the_tiles_of_a_wider_layer():
    zoo = _zoo_tool()
    wide = {"policy_kwargs": {"net_arch": {"pi": [64, 48]}}, "hardware": {"tile_size": 16, "preset": "paper"}}
    assert zoo.chips(wide) == "12 tiles of 16x16 (paper paper)"  # 48 outputs x 64 inputs: 3 x 4 tiles
    one = {"policy_kwargs": {"net_arch": {"pi": [32, 32]}}, "hardware": {"topology": "svd"}}
    assert zoo.chips(one) == "one 32x32 (typical svd)"


def test_every_agent_folder_has_a_current_model_card_with_its_reports_figures():
    zoo = _zoo_tool()
    agents = sorted({p.parents[2] for p in zoo.ZOO.glob("*/seed_*/report/report.json")})
    assert agents
    for agent in agents:
        card = (agent / "README.md").read_text()
        assert card == zoo.card(agent), f"{agent.name}: run python tools/zoo.py cards"
        live = [
            e
            for report in sorted(agent.glob("seed_*/report/report.json"))
            for e in json.loads(report.read_text())["hardware"]["live"]["reward"]["episodes"]
        ]
        assert f"**{sum(live) / len(live):.0f} +- " in card  # the pooled live mean, computed here
        assert f"--model zoo/photonic_snn_td3/{agent.name}/seed_" in card
