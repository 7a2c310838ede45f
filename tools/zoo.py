"""Ship a finished hybrid run as a zoo agent, and write the zoo's benchmark table.

    python tools/zoo.py add RUN_FOLDER --name HalfCheetah-v4_best [--seed-folder seed_0] [--episodes 10]
    python tools/zoo.py table

``add`` copies the run's small files (model zip, calibration/, config, args, command, summary,
evaluations, monitor) into ``zoo/photonic_snn_td3/NAME/seed_k/`` (never a replay buffer or a
checkpoint), writes the evaluate report into ``report/`` and Fig. 4, and stores ``reference_actions.npz``
(the deterministic actions on a few states, chip path and software path) for ``tests/test_zoo.py``.
A run resumed with ``-i`` brings the runs it continues: their small files go into ``resumed_from/K/``
(oldest first) and ``chain.json`` lists each one's folder, command, the last step it gave and its wall
time to there (from its monitor: the whole process, evaluations included).
``table`` prints one row per agent folder: mean +- std over its seeds and their evaluation episodes; a
resumed agent's row shows the command its chain started with and the wall time of the whole chain.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import yaml

from sb3_photonic_snn.cli.common import run_file

ROOT = Path(__file__).resolve().parents[1]
ZOO = ROOT / "zoo" / "photonic_snn_td3"
PARAMS = ("config.yml", "args.yml", "command.txt")  # in the run's ENV/ folder (the zoo's layout) or beside
FILES = ("summary.json", "evaluations.npz", "0.monitor.csv")


def add(run: Path, name: str, seed_folder: str, episodes: int) -> Path:
    from sb3_photonic_snn import PhotonicSNNTD3
    from sb3_photonic_snn.evaluation import collect_states

    summary = json.loads((run / "summary.json").read_text())
    env_id = summary["env"]
    dest = ZOO / name / seed_folder
    dest.mkdir(parents=True, exist_ok=True)
    for f in (*FILES, f"{env_id}.zip"):
        shutil.copy2(run / f, dest / f)
    for f in PARAMS:
        shutil.copy2(run_file(run, f), dest / f)
    shutil.copytree(run / "calibration", dest / "calibration", dirs_exist_ok=True)
    _copy_chain(run, dest)
    model_zip = dest / f"{env_id}.zip"
    py = [sys.executable, "-m"]
    evaluate = ["sb3_photonic_snn.evaluate", "--model", str(model_zip), "--episodes", str(episodes)]
    subprocess.run([*py, *evaluate, "--out", str(dest / "report")], check=True)
    subprocess.run([*py, "sb3_photonic_snn.figures", "--run", str(run), "--out", str(dest)], check=True)
    model = PhotonicSNNTD3.load(model_zip)
    states = collect_states(model, env_id, 8, seed=123, deployed=True)
    actions = model.predict(states, deterministic=True)[0]
    with model.software_path():
        software = model.predict(states, deterministic=True)[0]
    np.savez(
        dest / "reference_actions.npz",
        model=np.array(model_zip.name),
        states=states,
        actions=actions,
        software_actions=software,
    )
    localize(dest, {str(ROOT) + "/": "", str(_log_parent(run)) + "/": "logs/"})
    (dest.parent / "README.md").write_text(card(dest.parent))
    return dest


def _log_parent(run: Path) -> Path:
    """The folder above the run's ``-f`` log folder: its commands become ``-f logs/NAME``."""
    folder = yaml.safe_load(run_file(run, "args.yml").read_text()).get("log_folder") or str(run.parent)
    return Path(folder).resolve().parent


def localize(dest: Path, prefixes: dict[str, str]) -> None:
    """No local path in a shipped agent: every recorded path is relative to the file's own folder (the
    resume chain's ``-i`` and folders point into ``resumed_from/``), and the rest of each ``prefix`` in
    its commands and texts becomes its replacement (the log folder's parent becomes ``logs/``, rl-zoo's
    default; the repository root goes)."""
    chain_file = dest / "chain.json"
    links = json.loads(chain_file.read_text()) if chain_file.is_file() else []
    kept = {str(Path(link["folder"])): dest / "resumed_from" / str(k) for k, link in enumerate(links)}
    for k, link in enumerate(links):
        link["folder"] = f"resumed_from/{k}"
    if links:
        chain_file.write_text(json.dumps(links, indent=2) + "\n")
    for folder in [dest, *kept.values()]:
        _relink_agent(folder / "args.yml", folder, kept)
    _relative(
        dest / "summary.json", dest, ("run_dir", "model", "calibration_dir", "learning_curve"), "run_dir"
    )
    _relative(dest / "fig4.json", dest, ("run",), "run")
    _relative(dest / "report" / "report.json", dest / "report", ("model", "training_curve"), None)
    for path in sorted(dest.rglob("*")):
        if path.suffix in (".json", ".yml", ".txt", ".md") and path.is_file():
            text = original = path.read_text()
            for old, new in prefixes.items():
                text = text.replace(old, new)
            if text != original:
                path.write_text(text)


def _relink_agent(args_file: Path, folder: Path, kept: dict[str, Path]) -> None:
    """``trained_agent`` of a shipped run: into the ``resumed_from/K`` copy of the run it names."""
    if not args_file.is_file():
        return
    args = yaml.safe_load(args_file.read_text())
    agent = str(args.get("trained_agent") or "")
    if agent and Path(agent).is_absolute() and str(Path(agent).parent) in kept:
        args["trained_agent"] = os.path.relpath(kept[str(Path(agent).parent)] / Path(agent).name, folder)
        args_file.write_text(yaml.safe_dump(args, sort_keys=True))


def _relative(path: Path, folder: Path, keys: tuple[str, ...], base_key: str | None) -> None:
    """The absolute paths under ``keys`` of a JSON file: relative to ``folder`` (the file's), where the
    file's ``base_key`` path (the run folder it was written in) stands for ``folder``'s run folder."""
    if not path.is_file():
        return
    data = json.loads(path.read_text())
    before, base = dict(data), data.get(base_key) if base_key else None
    for key in keys:
        value = data.get(key)
        if not isinstance(value, str) or not Path(value).is_absolute():
            continue
        if base and Path(base).is_absolute() and (value + "/").startswith(base.rstrip("/") + "/"):
            value = str(folder / os.path.relpath(value, base))
        data[key] = os.path.normpath(os.path.relpath(value, folder))
    path.write_text(json.dumps(data, indent=1))
    md = path.with_suffix(".md")
    if md.is_file():  # the report's text names the model too
        text = md.read_text()
        for key in keys:
            if isinstance(before.get(key), str):
                text = text.replace(before[key], data[key])
        md.write_text(text)


def _copy_chain(run: Path, dest: Path) -> None:
    """The runs that ``run`` was resumed from, if any: their small files and ``chain.json``."""
    from sb3_photonic_snn.cli.figures import resume_chain

    links = []
    for k, (folder, until) in enumerate(resume_chain(run)[:-1]):
        keep = dest / "resumed_from" / str(k)
        keep.mkdir(parents=True, exist_ok=True)
        for f in PARAMS:
            shutil.copy2(run_file(folder, f), keep / f)
        for f in FILES[1:]:
            if (folder / f).is_file():
                shutil.copy2(folder / f, keep / f)
        links.append(
            {
                "folder": str(folder),  # made zoo-relative by localize
                "until_step": int(until),
                "command": (keep / "command.txt").read_text().strip(),
                "wall_s": monitor_wall(folder / FILES[2], until),
            }
        )
    if links:
        (dest / "chain.json").write_text(json.dumps(links, indent=2) + "\n")


def monitor_wall(monitor: Path, until: float) -> float:
    """Seconds from a monitor's start to the end of its last episode that ends by step ``until``."""
    data = np.genfromtxt(monitor, delimiter=",", skip_header=2, usecols=(1, 2), ndmin=2)
    done = np.cumsum(data[:, 0]) <= until
    return float(data[done, 1][-1]) if done.any() else 0.0


def _agent_rows() -> list[str]:
    rows = []
    for agent in sorted(p for p in ZOO.iterdir() if p.is_dir()):
        runs = []
        for summary in sorted(agent.glob("seed_*/summary.json")):
            report = json.loads((summary.parent / "report" / "report.json").read_text())
            command = (summary.parent / "command.txt").read_text().strip()
            config = yaml.safe_load((summary.parent / "config.yml").read_text())
            stats = json.loads(summary.read_text())
            if (chain := summary.parent / "chain.json").is_file():  # resumed: from where it started
                links = json.loads(chain.read_text())
                command = links[0]["command"]
                stats["wall_s"] += sum(link["wall_s"] for link in links)
            runs.append((stats, report, command, config))
        if runs:
            rows.append(_row(agent.name, runs))
    return rows


def _row(name: str, runs: list[tuple[dict, dict, str, dict]]) -> str:
    live = np.concatenate([r[1]["hardware"]["live"]["reward"]["episodes"] for r in runs])
    before = [r[0]["rewards"]["software_before_mapping"]["mean"] for r in runs]
    twin = [r[1]["hardware_vs_twin"]["mean_pct"] for r in runs]
    cosine = [r[0]["calibration_cosine"] for r in runs]
    wall = [r[0]["wall_s"] for r in runs]
    first, config = runs[0][0], runs[0][3]
    kw = config["policy_kwargs"]
    arch = kw.get("net_arch", {})
    sizes = f"actor {arch.get('pi')}, critic {arch.get('qf')}"
    return (
        f"| {first['env']} | {name.split('_', 1)[-1]} | {kw.get('time_steps', 1)} | {sizes} | "
        f"{chips(config)} | {first['steps']:,} (mapped at {first.get('mapped_at_step', '?')}) | "
        f"{np.mean(before):.0f} | "
        f"**{live.mean():.0f} +- {live.std():.0f}** ({len(runs)} seed{'s' * (len(runs) > 1)} x "
        f"{len(live) // len(runs)}) | "
        f"{np.mean(twin):.2f} % | {np.mean(cosine):.4f} | {np.mean(wall) / 3600:.2f} h | `{runs[0][2]}` |"
    )


def table() -> str:
    head = (
        "| env | preset | T | sizes | chips (L2) | steps | software reward before mapping | "
        "hardware reward (live chip) | hw vs twin (paper's metric) | mapping cosine | wall per seed | "
        "command (first seed) |"
    )
    return "\n".join([head, "|" + "---|" * 12, *_agent_rows()])


def chips(config: dict) -> str:
    """The chips L2 (``pi[0]`` in, ``pi[1]`` out) runs on: one chip of its size, or tiles."""
    pi = config["policy_kwargs"].get("net_arch", {}).get("pi", [16, 16])
    hw = config.get("hardware", {})
    kind = f"{hw.get('preset', 'typical')} {hw.get('topology', 'paper')}"
    tile = hw.get("tile_size")
    if tile:
        count = -(-pi[1] // tile) * -(-pi[0] // tile)
        return f"{count} tiles of {tile}x{tile} ({kind})"
    return f"one {pi[1]}x{pi[0]} ({kind})"


def card(agent: Path) -> str:
    """The model card of an agent folder (``README.md``): what it is, how each seed scores on the live
    chip, its twin and its software path, the paper's metric, the chips' energy, and the commands that
    trained, evaluate and play it.  Every figure is read from the seeds' ``summary.json`` and
    ``report/report.json``."""
    seeds = sorted(p.parent.parent for p in agent.glob("seed_*/report/report.json"))
    first = seeds[0]
    summary = json.loads((first / "summary.json").read_text())
    config = yaml.safe_load((first / "config.yml").read_text())
    env, preset = summary["env"], agent.name.split("_", 1)[1]
    kw = config["policy_kwargs"]
    arch = kw.get("net_arch", {})
    lines = [
        f"# {env}, preset `{preset}`",
        "",
        f"`photonic_snn_td3` (TD3 with a spiking actor, T = {kw.get('time_steps', 1)}): "
        f"actor {arch.get('pi')}, critic {arch.get('qf')}; L2 on {chips(config)}; "
        f"{summary['steps']:,} steps, {len(seeds)} seed{'s' * (len(seeds) > 1)}. Returns are "
        "deterministic episodes of the evaluate report (`report/`), env seed 0; falls are episodes that "
        "ended before the time limit.",
        "",
        "| seed | live chip | static twin | software path | hw vs twin | chip share of MACs | "
        "L2 chip TOPS/W |",
        "|---|---|---|---|---|---|---|",
    ]
    pooled = []
    for seed in seeds:
        r = json.loads((seed / "report" / "report.json").read_text())
        live, twin, soft = (
            r["hardware"]["live"]["reward"],
            r["hardware"]["static"]["reward"],
            r["software_reward"],
        )
        pooled += live["episodes"]
        energy = r.get("energy_estimate", {}).get("tops_per_w")
        lines.append(
            f"| {seed.name} | {_score(live)} | {_score(twin)} | {_score(soft)} | "
            f"{r['hardware_vs_twin']['mean_pct']:.2f} % | {r.get('chip_mac_fraction', 0):.2f} | "
            f"{'-' if energy is None else f'{energy:.2f}'} |"
        )
    lines += [
        "",
        f"Live chip over all seeds: **{np.mean(pooled):.0f} +- {np.std(pooled):.0f}** "
        f"({len(pooled)} episodes).",
        "",
        "Trained with (the first seed; the others change `--seed`):",
        "",
        "```bash",
        _first_command(first),
        "```",
        "",
        "Evaluate and play:",
        "",
        "```bash",
        f"python -m sb3_photonic_snn.evaluate --model zoo/photonic_snn_td3/{agent.name}/{first.name}/"
        f"{env}.zip --episodes 10 --out report/",
        f"python -m sb3_photonic_snn.enjoy --env {env} -f zoo --preset {preset} "
        f"--exp-id {first.name.split('_')[-1]}",
        "```",
        "",
    ]
    return "\n".join(lines)


def _score(reward: dict) -> str:
    falls = reward.get("falls")
    tail = "" if falls is None else f", {falls} fall{'s' * (falls != 1)}"
    return f"{reward['mean']:.0f} +- {reward['std']:.0f}{tail}"


def _first_command(seed: Path) -> str:
    chain = seed / "chain.json"
    if chain.is_file():
        return json.loads(chain.read_text())[0]["command"]
    return (seed / "command.txt").read_text().strip()


def write_cards() -> list[Path]:
    """``README.md`` in every agent folder with evaluated seeds."""
    written = []
    for agent in sorted(p for p in ZOO.iterdir() if p.is_dir() and any(p.glob("seed_*/report/report.json"))):
        (agent / "README.md").write_text(card(agent))
        written.append(agent / "README.md")
    return written


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True)
    a = sub.add_parser("add")
    a.add_argument("run", type=Path)
    a.add_argument("--name", required=True, help="agent folder, e.g. HalfCheetah-v4_best")
    a.add_argument("--seed-folder", default=None, help="default: seed_<the run's seed>")
    a.add_argument("--episodes", type=int, default=10)
    sub.add_parser("table")
    sub.add_parser("cards", help="write each agent folder's model card (README.md)")
    loc = sub.add_parser("localize", help="make every shipped agent's recorded paths relative")
    loc.add_argument("--prefix", nargs="*", default=[], metavar="OLD=NEW", help="e.g. /data/runs/=logs/")
    args = p.parse_args()
    if args.command == "localize":
        prefixes = {str(ROOT) + "/": "", **dict(item.split("=", 1) for item in args.prefix)}
        for dest in sorted({p.parent for p in ZOO.rglob("summary.json") if "resumed_from" not in p.parts}):
            localize(dest, prefixes)
    elif args.command == "cards":
        print("\n".join(map(str, write_cards())))
    elif args.command == "add":
        seed = yaml.safe_load(run_file(args.run, "args.yml").read_text())["seed"]
        print(add(args.run, args.name, args.seed_folder or f"seed_{seed}", args.episodes))
    else:
        print(table())


if __name__ == "__main__":
    main()
