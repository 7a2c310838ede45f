"""The train command's closing summary: ``summary.json`` and the table it prints.

For the hybrid pipeline the paper's metric comes first (the live chip against the deployed network's
software twin), then the labelled rewards of each stage and the change that mapping and fine-tuning made
to the network (against the pre-mapping software network's actions).
"""

from __future__ import annotations

import contextlib
import json
from pathlib import Path
from typing import Any

from sb3_photonic_snn.cli.common import EVAL_SEED_OFFSET, recorded
from sb3_photonic_snn.cli.config import ConfigError
from sb3_photonic_snn.policies import SpikingTD3Policy
from sb3_photonic_snn.td3 import PhotonicSNNTD3


def summarize(manager, model) -> dict:
    """``summary.json`` of a finished run of ``manager`` (a PhotonicExperimentManager), printed, and the
    run's learning curve (``learning_curve.png``)."""
    from sb3_photonic_snn.cli.figures import training_curve
    from sb3_photonic_snn.evaluation import deviation_stats, episode_rewards, paper_metric

    args, run_dir, hybrid = manager.args, Path(manager.save_path), manager.pipeline == "hybrid"
    stages = manager.hybrid_stages
    n, seed = max(args.eval_episodes, 1), args.seed + EVAL_SEED_OFFSET
    summary: dict[str, Any] = {
        "status": "complete",
        "env": args.env,
        "algo": args.algo,
        "pipeline": args.pipeline,
        "mapping": manager.hardware.mapping if hybrid else None,
        "fine_tuning": ("with the chip's read noise" if manager.hardware.read_noise else "exact")
        if hybrid
        else None,
        "hardware": manager.hardware.as_dict() if hybrid else None,  # with its mapping preset filled in
        "steps": int(model.num_timesteps),
        "wall_s": manager.wall_s,
        "run_dir": str(run_dir),
        "model": str(run_dir / f"{args.env}.zip"),
    }
    if getattr(model, "calibration", None) is not None:
        summary.update(_calibration_files(model, args, run_dir))
    if not stages or model.hardware_mode is None:
        spiking = isinstance(model.policy, SpikingTD3Policy)
        with model.software_path() if spiking else contextlib.nullcontext():
            summary["software_reward"] = episode_rewards(model, manager.summary_env(model), n, seed)
    else:
        summary["mapped_at_step"] = stages.mapped_at_step
        summary["other_chip_layers"] = stages.other_layers  # hardware.layers beyond the MZI's
        summary["chip_mac_fraction"] = model.hardware.chip_fraction()
        summary["probe_seed"] = manager.probe_seed  # probe_states(env, seed, 200): the metrics' states
        # the paper's metric on evaluate's default states (1000 from env seed 0): one number for both
        summary["hardware_vs_twin"] = paper_metric(model, args.env)
        twin = model.predict(manager.states, deterministic=True)[0]
        summary["change_from_mapping_and_finetuning"] = deviation_stats(
            twin, stages.pre_mapping_actions, model.action_space
        )
        summary["rewards"] = {
            "software_before_mapping": stages.before_mapping,
            "chip_right_after_mapping": stages.after_mapping,
            "chip_after_finetuning_twin": episode_rewards(model, args.env, n, seed),
            "chip_after_finetuning_live": _live_rewards(model, args.env, n, seed),
        }
    with contextlib.suppress(ConfigError):  # a run too short for one finished episode has no curve
        summary["learning_curve"] = str(
            training_curve(run_dir, run_dir / "learning_curve.png", summary.get("mapped_at_step"))
        )
    paths = ("run_dir", "model", "calibration_dir", "learning_curve")  # recorded relative to the run folder
    (run_dir / "summary.json").write_text(json.dumps(recorded(summary, run_dir, paths), indent=1))
    print_summary(summary)
    return summary


def _live_rewards(model: PhotonicSNNTD3, env_id: str, n: int, seed: int) -> dict[str, Any]:
    from sb3_photonic_snn.evaluation import chip_in_slot, episode_rewards

    with chip_in_slot(model, "live"):
        return episode_rewards(model, env_id, n, seed)


def _calibration_files(model: PhotonicSNNTD3, args, run_dir: Path) -> dict[str, Any]:
    from sb3_photonic_snn.cli.plots import similarity_curve

    cal = model.calibration
    cal_dir = cal.save(run_dir / "calibration")
    similarity_curve(
        {"cosine similarity": (cal.measurements_history, cal.cosine_history)},
        cal_dir / "similarity.png",
        "measurements",
        f"{args.env}: final {cal.cosine:.4f}",
    )
    return {"calibration_cosine": cal.cosine, "calibration_dir": str(cal_dir)}


def _reward(r: dict[str, Any]) -> str:
    return f"{r['mean']:.1f} +- {r['std']:.1f}"


def _deviation(d: dict[str, Any]) -> str:
    return f"{d['mean_pct']:.2f}% mean, {d['p95_pct']:.2f}% p95, {d['max_pct']:.1f}% max"


def print_summary(s: dict[str, Any]) -> None:
    how = f" (mapping: {s['mapping']}; fine-tuning {s['fine_tuning']})" if s.get("mapping") else ""
    rows = [
        ("env", s["env"]),
        ("pipeline", s["pipeline"] + how),
        ("steps", f"{s['steps']} in {s['wall_s']:.0f} s"),
    ]
    if "software_reward" in s:
        rows.append(("software reward", _reward(s["software_reward"])))
    if "hardware_vs_twin" in s:
        d = s["hardware_vs_twin"]
        flips = f"; spikes differ on {100 * d['spike_flip_fraction']:.1f}% of the states"
        label = f"hw vs twin (paper's metric, {d['n_states']} deployed states)"  # summary.json says which
        rows.append((label, _deviation(d) + flips))
        r = s["rewards"]
        rows += [
            ("reward: software, before mapping", _reward(r["software_before_mapping"])),
            ("reward: chip, right after mapping", _reward(r["chip_right_after_mapping"])),
            ("reward: chip after fine-tuning, live", _reward(r["chip_after_finetuning_live"])),
            ("reward: its software twin", _reward(r["chip_after_finetuning_twin"])),
            ("change from mapping + fine-tuning", _deviation(s["change_from_mapping_and_finetuning"])),
        ]
    if "calibration_cosine" in s:
        rows.append(("calibration similarity", f"{s['calibration_cosine']:.4f}"))
    for name, layer in (s.get("other_chip_layers") or {}).items():
        rows.append((f"calibration similarity, {name}", f"{layer['cosine']:.4f}"))
    if "chip_mac_fraction" in s:
        rows.append(("actor MACs on chips", f"{100 * s['chip_mac_fraction']:.1f}%"))
    rows += [("model", s["model"]), ("run folder", s["run_dir"])]
    width = max(len(k) for k, _ in rows)
    print("\n" + "-" * (width + 40))
    for k, v in rows:
        print(f"{k:<{width}}  {v}")
    print("-" * (width + 40))
