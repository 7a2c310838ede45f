"""Sweeps and searches on Ray Tune: every trial is one run of the train command.

    python -m sb3_photonic_snn.sweep --config sweeps/fig5_pendulum.yml [--address ray://HOST:10001]

The sweep yaml names the env, the pipeline, the budget, the seeds and a ``grid``: each key is a
``-params`` key (a hyperparameter, ``policy_kwargs.X`` or ``hardware.X``) with a list of values, or a
mapping of label to value.  ``search: grid`` (default) runs every combination for every seed; ``random``
and ``optuna`` (Ray Tune's ``OptunaSearch``) draw ``num_samples`` configurations from the same lists.

Ray runs on this machine's cores unless ``--address`` joins a cluster; each trial takes one CPU, so
trials run side by side.  Trials write normal run folders under ``--log-folder`` (``evaluate``,
``figures`` and the plots work on each).  The sweep's state lives in ``--storage/NAME``; running the same
command again after a kill restores it (Ray's ``Tuner.restore``): finished trials are kept, the others
run again.  Results: ``results.csv``, ``results.md`` (one row per configuration: mean +- std over seeds
of the final and the best evaluation, the steps to the threshold, the wall time) and one Fig. 5-style
plot per grid key (``curves_<name>.png``: evaluation reward against steps, a line per value and a band
over the seeds).  ``--include`` adds the trials of an earlier sweep of the same grid (its
``results.json``) to the table and plots: a grid run in slices, on several machines or sessions.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from sb3_photonic_snn.cli.common import add_version, run_cli, writable_folder
from sb3_photonic_snn.cli.config import ConfigError, read_yaml

SEARCHES = ("grid", "random", "optuna")


@dataclasses.dataclass
class Sweep:
    name: str
    env: str
    grid: dict[str, dict[str, Any]]  # key -> {label: value}
    seeds: list[int]
    n_timesteps: int
    pipeline: str = "software"
    params: list[str] = dataclasses.field(default_factory=list)  # fixed -params for every trial
    names: dict[str, str] = dataclasses.field(default_factory=dict)  # short axis names for the plots
    threshold: float | None = None
    window: int = 10
    eval_freq: int = 2000
    eval_episodes: int = 5
    search: str = "grid"
    num_samples: int = 10

    @property
    def total_trials(self) -> int:
        """Every combination for every seed (grid), else the number of draws."""
        return (
            math.prod(len(v) for v in self.grid.values()) * len(self.seeds)
            if self.search == "grid"
            else self.num_samples
        )

    def axis(self, key: str) -> str:
        return self.names.get(key, key.rsplit(".", 1)[-1])


def load_sweep(path: str | Path) -> Sweep:
    path = Path(path)
    data = read_yaml(path, "sweep file")
    if not isinstance(data, dict) or not isinstance(data.get("grid"), dict) or not data["grid"]:
        raise ConfigError(f"{path}: a sweep needs env, n_timesteps, seeds and a non-empty grid mapping")
    fields = {f.name for f in dataclasses.fields(Sweep)}
    unknown = set(data) - fields
    if unknown:
        raise ConfigError(f"unknown sweep key(s) {sorted(unknown)} in {path}; known: {sorted(fields)}")
    data.setdefault("name", path.stem)
    data["grid"] = {k: _labelled(k, v) for k, v in data["grid"].items()}
    try:
        sweep = Sweep(**data)
    except TypeError as err:
        raise ConfigError(f"{path}: {err}") from err
    if sweep.search not in SEARCHES:
        raise ConfigError(f"search must be one of {SEARCHES}, got {sweep.search!r}")
    if not sweep.seeds or sweep.n_timesteps < 1:
        raise ConfigError(f"{path}: seeds must list at least one seed and n_timesteps be >= 1")
    return sweep


def _labelled(key: str, values: Any) -> dict[str, Any]:
    if isinstance(values, dict):
        return {str(k): v for k, v in values.items()}
    if isinstance(values, list) and values:
        return {str(v): v for v in values}
    raise ConfigError(f"grid.{key} must be a non-empty list or a mapping of label to value")


def trial_argv(sweep: Sweep, config: dict[str, Any], log_folder: str) -> list[str]:
    """The train command's arguments for one trial (``config``: grid labels and the seed)."""
    params = [f"{key}:{sweep.grid[key][config[key]]!r}" for key in sweep.grid]
    argv = ["--env", sweep.env, "--pipeline", sweep.pipeline, "--seed", str(config["seed"])]
    argv += ["-n", str(sweep.n_timesteps), "-f", log_folder, "--eval-freq", str(sweep.eval_freq)]
    argv += ["--eval-episodes", str(sweep.eval_episodes), "--verbose", "0"]
    return [*argv, "-params", *sweep.params, *params]


def trial_metrics(run_dir: Path, sweep: Sweep) -> dict[str, Any]:
    """What a finished trial reports: its evaluation curve, final and best mean evaluation reward,
    the steps to the threshold (training episodes' moving average) and the wall time."""
    from sb3_photonic_snn.cli.figures import steps_to

    evaluations = np.load(run_dir / "evaluations.npz")
    means = evaluations["results"].mean(axis=1)
    summary = json.loads((run_dir / "summary.json").read_text())
    return {
        "final_reward": float(means[-1]),
        "best_reward": float(means.max()),
        "steps_to_threshold": steps_to(run_dir, sweep.threshold, sweep.window)
        if sweep.threshold is not None
        else None,
        "wall_s": float(summary["wall_s"]),
        "eval_steps": evaluations["timesteps"].tolist(),
        "eval_means": means.tolist(),
        "run_dir": str(run_dir),
    }


def exit_with_parent(poll_s: float = 1.0) -> None:
    """End this process once its parent, or Ray's raylet (``RAY_RAYLET_PID``, which Ray sets in its
    workers), is gone.  A trial worker's parent is the raylet; when the sweep is killed (SIGKILL, a
    machine's session ending) the worker only notices at its next Ray call, after training, so it would
    finish a run the restored sweep never counts, beside the rerun."""
    parent, raylet = os.getppid(), os.environ.get("RAY_RAYLET_PID", "")

    def gone() -> bool:
        if os.getppid() != parent:
            return True
        try:
            if raylet.isdigit():
                os.kill(int(raylet), 0)  # signal 0: only asks whether the process exists
        except ProcessLookupError:
            return True
        except PermissionError:  # exists, under another user
            pass
        return False

    def watch() -> None:
        while not gone():
            time.sleep(poll_s)
        os._exit(1)

    if not any(t.name == "exit-with-parent" for t in threading.enumerate()):
        threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()


def run_trial(config: dict[str, Any], spec: dict[str, Any], log_folder: str) -> None:
    """Ray Tune's function trainable: one train command in this worker, then one report.  ``config``
    holds the trial's grid labels and seed; ``spec`` the sweep file (``tune.with_parameters``)."""
    from ray import tune

    from sb3_photonic_snn.cli import train

    exit_with_parent()
    sweep = Sweep(**spec)
    t0 = time.perf_counter()
    summary = train.run(train.parse_args(trial_argv(sweep, config, log_folder)))
    metrics = trial_metrics(Path(summary["run_dir"]), sweep)
    tune.report({**metrics, "trial_wall_s": time.perf_counter() - t0})


def param_space(sweep: Sweep) -> dict[str, Any]:
    from ray import tune

    pick = tune.grid_search if sweep.search == "grid" else tune.choice
    space: dict[str, Any] = {key: pick(list(values)) for key, values in sweep.grid.items()}
    space["seed"] = pick(list(sweep.seeds))
    return space


def make_tuner(sweep: Sweep, args: argparse.Namespace):
    """A new Tuner, or the stored one restored (a rerun after a kill continues the sweep)."""
    from ray import tune

    storage = str(Path(args.storage).resolve())
    path = os.path.join(storage, sweep.name)
    log_folder = str(Path(args.log_folder).resolve())
    trainable = tune.with_parameters(run_trial, spec=dataclasses.asdict(sweep), log_folder=log_folder)
    trainable = tune.with_resources(trainable, {"cpu": 1})
    if tune.Tuner.can_restore(path):
        print(f"restoring the sweep stored in {path}")
        return tune.Tuner.restore(path, trainable, resume_unfinished=True, resume_errored=True)
    search_alg = None
    if sweep.search == "optuna":
        from ray.tune.search.optuna import OptunaSearch

        search_alg = OptunaSearch(metric="best_reward", mode="max", seed=0)
    samples = 1 if sweep.search == "grid" else sweep.num_samples
    return tune.Tuner(
        trainable,
        param_space=param_space(sweep),
        tune_config=tune.TuneConfig(search_alg=search_alg, num_samples=samples),
        run_config=tune.RunConfig(name=sweep.name, storage_path=storage, verbose=1),
    )


def results_only(sweep: Sweep, args: argparse.Namespace) -> dict[str, Any]:
    """The table and plots of the trials Ray has stored so far (no Ray started)."""
    from sb3_photonic_snn.cli.sweep_results import included_trials, stored_trials, write_results

    extra = included_trials(sweep, args.include)
    stored = Path(args.storage) / sweep.name
    trials, failed, span = [], 0, 0.0
    if any(stored.glob("experiment_state-*.json")):
        trials, failed, span = stored_trials(stored, [*sweep.grid, "seed"])
    elif not args.include:
        raise ConfigError(f"no stored sweep in {stored}: run the sweep first (or give its --storage)")
    out = writable_folder(args.out or stored)
    label = "stored results so far; first trial's start to last trial's end"
    trials, failed, span, label = _with_included(sweep, extra, args.include, trials, failed, span, label)
    return write_results(sweep, trials, failed, span, out, wall_label=label)


def _with_included(sweep, extra, files, trials, failed, wall, label) -> tuple:
    """The trials, failures, wall time and its label for ``write_results``, with ``extra`` (the runs
    read from the ``--include`` ``files``) added."""
    from sb3_photonic_snn.cli.sweep_results import merged

    if not files:
        return trials, failed, wall, label
    head = f"{len(extra)} of them from --include {', '.join(files)}; "
    if trials:
        return merged(sweep, trials, extra), failed, wall, head + f"the others: {label}"
    walls = sum(float(t.get("wall_s", 0.0)) for t in extra)  # no sweep of its own: the trials' own walls
    return merged(sweep, trials, extra), failed, walls, head + "their training walls add up to"


def sweep_command(args: argparse.Namespace) -> dict[str, Any]:
    sweep = load_sweep(args.config)
    if args.results_only:
        return results_only(sweep, args)
    import ray

    from sb3_photonic_snn.cli.sweep_results import included_trials, write_results

    extra = included_trials(sweep, args.include)  # read now: a bad --include fails before the sweep
    out = writable_folder(args.out or Path(args.storage) / sweep.name)
    writable_folder(args.log_folder)
    # Ray starts its workers at niceness 15, so trials beside other work on the same machine get only
    # its leftovers; 0 gives each trial its one core (a cluster's own setting, if any, wins)
    os.environ.setdefault("RAY_worker_niceness", "0")
    local = args.address is None  # "local": always a new instance here, never a stale one
    ray.init(
        address="local" if local else args.address,
        num_cpus=args.cpus if local else None,
        include_dashboard=False,
    )
    try:
        t0 = time.perf_counter()
        grid = make_tuner(sweep, args).fit()
        wall = time.perf_counter() - t0
    finally:
        ray.shutdown()
    trials = [{**r.config, **r.metrics} for r in grid if r.error is None and "final_reward" in r.metrics]
    failed = sum(1 for r in grid if r.error is not None)
    trials, failed, wall, label = _with_included(
        sweep, extra, args.include, trials, failed, wall, "sweep wall time"
    )
    return write_results(sweep, trials, failed, wall, out, wall_label=label)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m sb3_photonic_snn.sweep", description=__doc__.split("\n")[0])
    add_version(p)
    p.add_argument("--config", required=True, help="the sweep yaml")
    p.add_argument("-f", "--log-folder", default="logs", help="where the trials' run folders go")
    p.add_argument("--storage", default="sweeps_out", help="Ray Tune's experiment storage (resume state)")
    p.add_argument("--out", default=None, help="folder for the table and plots (default: STORAGE/NAME)")
    p.add_argument("--address", default=None, help="a running Ray cluster (default: start one here)")
    p.add_argument("--cpus", type=int, default=os.cpu_count(), help="local cores for trials")
    p.add_argument(
        "--include",
        action="append",
        default=[],
        metavar="RESULTS_JSON",
        help="count the trials of an earlier sweep of this grid (its results.json) in the table and plots; "
        "repeatable",
    )
    p.add_argument(
        "--results-only", action="store_true", help="write the table and plots of the trials stored so far"
    )
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    return run_cli(sweep_command, parse_args(argv))[0]


if __name__ == "__main__":
    raise SystemExit(main())
