"""Fig. 5(b) with L2 on the chip: the table of the two placement sweeps, from their run folders.

    python benchmarks/fig5b_chip.py [--runs /work/runs/fig5b] [--out docs/benchmarks/fig5b_chip] \
        [--reads 1 4]

Reads every finished hybrid run under ``--runs`` (the sweeps ``sweeps/fig5b_chip_one.yml`` and
``sweeps/fig5b_chip_tiles.yml`` write them there with ``-f``): its ``config.yml`` (hidden size, tile
size), ``args.yml`` (seed) and ``summary.json`` (the stages' rewards, the paper's metric, the mapping's
cosine) and ``calibration/result.json`` (the ceiling).  One row per size and placement, mean +- std over
the seeds found: the software reward right before mapping, the chip's after fine-tuning (live, and its
static twin), hw vs twin (% of the action range), the mapping's cosine and its fraction of the ceiling,
and the chip reward over the software one; and hw vs twin measured again for each of ``--reads``, with the
live chip averaging that many readouts per forward (``model.live_reads``): the run's model on the 200
states of the summary's ``probe_seed``, which every process re-makes since ``probe_states`` seeds its
actions (runs of code before that measured theirs on other states; none: skipped).  Writes
``results.md`` and ``results.json`` to ``--out``, keeping the rows of an earlier ``results.json``
whose run folders are gone (a trial is one per hidden size, placement and seed; a run found again
replaces its row), so a lost runs folder loses no row.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import yaml


def averaged_metric(run: Path, env_id: str, probe_seed: int, reads: int) -> float:
    """hw vs twin (%) of the run's final model with the live chip averaging ``reads`` readouts."""
    from sb3_photonic_snn import PhotonicSNNTD3
    from sb3_photonic_snn.evaluation import hardware_vs_twin
    from sb3_photonic_snn.pipeline.hybrid import probe_states

    model = PhotonicSNNTD3.load(run / f"{env_id}.zip")
    model.live_reads = reads
    return hardware_vs_twin(model, probe_states(env_id, probe_seed, 200))["mean_pct"]


def one_run(run: Path, reads: tuple[int, ...] = ()) -> dict | None:
    summary_file = run / "summary.json"
    if not summary_file.is_file():
        return None
    summary = json.loads(summary_file.read_text())
    if summary.get("status") != "complete" or "rewards" not in summary:
        return None
    env_dir = next(p for p in run.iterdir() if (p / "config.yml").is_file())
    config = yaml.safe_load((env_dir / "config.yml").read_text())
    args = yaml.safe_load((env_dir / "args.yml").read_text())
    cal = json.loads((run / "calibration" / "result.json").read_text())
    r = summary["rewards"]
    hidden = config["policy_kwargs"]["net_arch"]["pi"][0]
    tile = config["hardware"].get("tile_size")
    return {
        "hidden": hidden,
        "placement": "one chip" if not tile or tile == hidden else f"{(hidden // tile) ** 2} tiles of {tile}",
        "seed": args["seed"],
        "software_before_mapping": r["software_before_mapping"]["mean"],
        "chip_live": r["chip_after_finetuning_live"]["mean"],
        "chip_twin": r["chip_after_finetuning_twin"]["mean"],
        "hw_vs_twin_pct": summary["hardware_vs_twin"]["mean_pct"],
        "cosine": summary["calibration_cosine"],
        "ceiling": cal.get("ceiling"),
        "wall_s": summary["wall_s"],
        "run": str(run),
        "hw_vs_twin_by_reads": {
            str(k): averaged_metric(run, summary["env"], summary["probe_seed"], k) for k in reads
        },
    }


def merged(previous: Path, found: list[dict]) -> list[dict]:
    """The rows found now, plus those of ``previous`` for trials not found again."""
    key = lambda r: (r["hidden"], r["placement"], r["seed"])  # noqa: E731
    old = json.loads(previous.read_text())["rows"] if previous.is_file() else []
    new = {key(r) for r in found}
    return sorted([*(r for r in old if key(r) not in new), *found], key=key)


def _pm(values: list[float], digits: int = 0) -> str:
    return f"{np.mean(values):.{digits}f} +- {np.std(values):.{digits}f}"


def table(rows: list[dict]) -> list[str]:
    reads = sorted({int(k) for r in rows for k in r.get("hw_vs_twin_by_reads", {})})
    lines = [
        "| hidden | placement | seeds | software before mapping | chip (live) after fine-tuning | its twin "
        "| chip / software | hw vs twin (%) | "
        + "".join(f"R = {k} (%) | " for k in reads)
        + "cosine | of the ceiling |",
        "|---" * (10 + len(reads)) + "|",
    ]
    keys = sorted({(r["hidden"], r["placement"]) for r in rows}, key=lambda k: (k[0], k[1] != "one chip"))
    for hidden, placement in keys:
        group = [r for r in rows if (r["hidden"], r["placement"]) == (hidden, placement)]
        ratio = [r["chip_live"] / r["software_before_mapping"] for r in group]
        fraction = [r["cosine"] / r["ceiling"] for r in group if r["ceiling"]]
        measured = [r.get("hw_vs_twin_by_reads", {}) for r in group]
        by_reads = [[m[str(k)] for m in measured if str(k) in m] for k in reads]
        at_reads = "".join(f"{_pm(v, 2) if v else '-'} | " for v in by_reads)
        software, live = [r["software_before_mapping"] for r in group], [r["chip_live"] for r in group]
        lines.append(
            f"| {hidden} | {placement} | {sorted(r['seed'] for r in group)} | {_pm(software)} | {_pm(live)} "
            f"| {_pm([r['chip_twin'] for r in group])} | {_pm(ratio, 3)} "
            f"| {_pm([r['hw_vs_twin_pct'] for r in group], 2)} | {at_reads}"
            f"{_pm([r['cosine'] for r in group], 4)} "
            f"| {_pm(fraction, 4) if fraction else '-'} |"
        )
    return lines


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--runs", default="/work/runs/fig5b")
    p.add_argument("--out", default="docs/benchmarks/fig5b_chip")
    p.add_argument("--reads", type=int, nargs="*", default=[1, 4], help="live readouts, a column each")
    args = p.parse_args()
    runs = sorted(Path(args.runs).glob("photonic_snn_td3/HalfCheetah-v4_*"))
    out = Path(args.out)
    rows = merged(
        out / "results.json", [row for run in runs if (row := one_run(run, tuple(args.reads))) is not None]
    )
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps({"rows": rows}, indent=1))
    text = [f"# Fig. 5(b) with L2 on the chip: {len(rows)} finished runs", "", *table(rows), ""]
    (out / "results.md").write_text("\n".join(text))
    print("\n".join(text))


if __name__ == "__main__":
    main()
