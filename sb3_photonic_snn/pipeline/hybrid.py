"""The hybrid pipeline inside the zoo's single ``learn()`` call: pretrain, map the MZI layer onto the
simulated chip at the split step (an SB3 callback), fine-tune with it there.

``-n`` (or the yaml's ``n_timesteps``) counts every step; ``hardware.finetune_steps`` of them run with
the layer on the chip, the rest before.  The mapping's record (the stages the summary reports) is
written to ``hybrid_stages.json`` in the run folder, so that ``-i`` on a checkpoint taken after the
mapping goes on fine-tuning on the chip instead of mapping again.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from sb3_photonic_snn import persistence
from sb3_photonic_snn.callbacks import MZIMappingCallback
from sb3_photonic_snn.mzi_layers import HARDWARE_MODES, PHASE_LAYERS, starts_from_phases
from sb3_photonic_snn.photonics import PhotonicBackend
from sb3_photonic_snn.pipeline.chips import layer_tiles, make_layer_chip
from sb3_photonic_snn.pipeline.hardware_config import ConfigError, HardwareConfig
from sb3_photonic_snn.td3 import PhotonicSNNTD3

STAGES_FILE = "hybrid_stages.json"  # the mapping's record, in the run folder of the run that mapped


def split_steps(total: int, hw: HardwareConfig, resumed: bool = False) -> tuple[int, int]:
    """``(pretraining, fine-tuning)`` steps of a hybrid run of ``total`` steps.  Fine-tuning takes
    ``hardware.finetune_steps``; without it, every step after ``hardware.map_step``.  A ``resumed``
    run (``-i``) may spend all of them on the chip: it maps its pre-trained model at the start."""
    if hw.finetune_steps is not None:
        finetune = hw.finetune_steps
        if hw.map_step is not None and hw.map_step + finetune != total:
            raise ConfigError(
                f"hardware.map_step ({hw.map_step}) + hardware.finetune_steps ({finetune}) is not the "
                f"run's {total} steps (-n and n_timesteps count both stages): give only finetune_steps"
            )
    elif hw.map_step is not None:
        finetune = total - hw.map_step
    else:
        raise ConfigError("--pipeline hybrid needs hardware.finetune_steps (the steps on the chip)")
    if not 0 <= finetune <= total or (finetune == total and not resumed):
        limit = "at most" if resumed else "below"
        raise ConfigError(
            f"hardware.finetune_steps ({finetune}) must be {limit} the run's {total} steps "
            "(-n counts pretraining and fine-tuning together)"
        )
    return total - finetune, finetune


@dataclasses.dataclass
class HybridStages:
    """What the hybrid pipeline records of its mapping, for the summary and for a resumed run
    (``hybrid_stages.json`` in the run folder of the run that mapped).

    :param before_mapping: the software path's deterministic episode rewards, right before mapping.
    :param pre_mapping_actions: the software actions on the fixed probe states, right before mapping.
    :param after_mapping: the episode rewards with the chip installed, right after mapping.
    :param mapped_at_step: the step of the MZI layer's mapping.
    :param probe_seed: the seed of the probe states (``probe_states(env, seed, 200)``).
    :param other_layers: the layers ``hardware.layers`` added, by name: cosine, measurements, step (and
        the reward right after, with ``layer_stagger``).
    :param mzi_mapped_at_step: the step of the MZI layer's mapping (later than ``mapped_at_step`` when
        ``hardware.layers`` maps L1 first).
    :param mzi_after_mapping: the episode rewards right after the MZI layer's mapping, when it came
        later than the first.
    """

    before_mapping: dict[str, Any] | None = None
    pre_mapping_actions: np.ndarray | None = None
    after_mapping: dict[str, Any] | None = None
    mapped_at_step: int | None = None
    probe_seed: int | None = None
    other_layers: dict[str, dict[str, Any]] = dataclasses.field(default_factory=dict)
    mzi_mapped_at_step: int | None = None
    mzi_after_mapping: dict[str, Any] | None = None

    def save(self, run_dir: Path) -> None:
        """As JSON in ``run_dir`` (the actions as lists)."""
        data = dataclasses.asdict(self)
        if self.pre_mapping_actions is not None:
            data["pre_mapping_actions"] = np.asarray(self.pre_mapping_actions).tolist()
        (run_dir / STAGES_FILE).write_text(json.dumps(data))

    @staticmethod
    def from_json(data: dict[str, Any]) -> HybridStages:
        """The record of :meth:`save` (an older record's missing fields are None)."""
        known = {f.name for f in dataclasses.fields(HybridStages)}
        stages = HybridStages(**{k: v for k, v in data.items() if k in known})
        if stages.pre_mapping_actions is not None:
            stages.pre_mapping_actions = np.asarray(stages.pre_mapping_actions)
        return stages


def stages_of_mapped_checkpoint(path: str) -> HybridStages | None:
    """The mapping's record of the run that saved ``path``, when that model is already on the chip
    (a checkpoint of the fine-tuning stage); None for any other model, or no ``path``."""
    if not path:
        return None
    try:
        mapped = persistence.is_mapped(Path(path))
    except (ValueError, OSError, *persistence.FILE_ERRORS):
        return None  # not readable: the load that follows names the problem
    if not mapped:
        return None
    record = Path(path).parent / STAGES_FILE
    if not record.is_file():
        raise ConfigError(
            f"{path} is already on the chip, but its run folder has no {STAGES_FILE} (the mapping's "
            "record, written when the pipeline maps): continue it with --pipeline software"
        )
    try:
        data = json.loads(record.read_text())
        return HybridStages.from_json(data)
    except (OSError, ValueError, TypeError, AttributeError) as err:
        raise ConfigError(f"cannot read {record}: {err}") from err


def chip_settings(model: PhotonicSNNTD3, hw: HardwareConfig) -> None:
    """The model's flags a hardware block sets for the chip stage: fine-tuning with the read noise
    (``read_noise``), the membrane margin (``margin``), the live chip's averaged readouts
    (``live_reads``) and the trained digital side of each chip layer (``digital``).  A model that
    continues (``-i``) with another ``read_noise`` than it was saved with has its static chip modules
    built again, so that the new setting holds from its first update."""
    changed = model.train_with_read_noise != hw.read_noise
    model.train_with_read_noise = hw.read_noise
    if changed:
        model.hardware.rebuild()
    model.chip_digital = hw.digital
    model.threshold_margin = hw.margin  # applies in static mode only (check_entry)
    model.live_reads = hw.live_reads


def mapping_order(model: PhotonicSNNTD3, hw: HardwareConfig) -> list[int | None]:
    """The layers the hybrid pipeline maps, in order (None: the MZI layer, always mapped): ``mzi``, the
    MZI layer alone; ``all``, every layer from L1 to the output layer, so that each mapping's error is
    met by the layers after it while they still learn; a list, in its own order (the MZI layer first
    when the list leaves it out)."""
    actor = model.spiking_policy.actor
    chosen = hw.layers
    wanted = [] if chosen == "mzi" else range(actor.n_layers) if chosen == "all" else chosen
    order: list[int | None] = []
    for i in wanted:
        try:
            index = model.hardware.slot(int(i)).index
        except ValueError as err:
            raise ConfigError(f"hardware.layers: {err}") from err
        slot = None if index == actor.mzi_index else index
        if slot not in order:
            order.append(slot)
    return order if None in order else [None, *order]


def unmapped_layers(model: PhotonicSNNTD3, hw: HardwareConfig) -> list[int | None]:
    """The layers of :func:`mapping_order` not on a chip yet (a checkpoint saved between two mappings
    of a ``layer_stagger`` schedule has some), in order."""
    order = mapping_order(model, hw)
    return [i for i in order if model.hardware.slot(i).mode not in HARDWARE_MODES]


def other_layers(model: PhotonicSNNTD3, hw: HardwareConfig) -> list[int]:
    """The layers besides the MZI layer that ``hardware.layers`` puts on chips, in mapping order."""
    return [i for i in mapping_order(model, hw) if i is not None]


def start_hardware_aware(model: PhotonicSNNTD3, hw: HardwareConfig) -> None:
    """With ``hardware.hardware_aware``, every layer ``hardware.layers`` adds trains in its chips' phases
    from now on (a :class:`~sb3_photonic_snn.mzi_layers.TiledPhaseLayer` of :func:`layer_tiles`), unless
    it already does (a checkpoint of that stage); the MZI layer's starts with its chip
    (:func:`~sb3_photonic_snn.pipeline.chips.make_chip`).  Each phase layer is printed with the cosine
    of its weight to the software layer it started from: at the stage's start, what its projection onto the
    chips cost."""
    if not hw.hardware_aware:
        return
    from sb3_photonic_snn.photonics.programming import cosine_similarity

    for layer in mapping_order(model, hw):
        slot = model.hardware.slot(layer)
        if layer is not None and slot.mode is None:
            topology, size = layer_tiles(model, hw, layer)
            model.enable_hardware_aware(topology, layer=layer, tile_size=size)
        module = slot.module()
        if not isinstance(module, PHASE_LAYERS):
            continue
        software = slot.actor.software_layer(slot.index).weight.detach().double().cpu().numpy()
        layout = getattr(module, "layout", None)
        chips = f"{layout.n_tiles} tiles of {module.topology.n}" if layout else "one chip"
        cosine = cosine_similarity(slot.target_weight(), software)
        print(f"hardware-aware training of {slot.name} on {chips}: cosine {cosine:.4f} of its weight to "
              "the software layer (the projection; after a resume, also what it has trained)")  # fmt: skip


class HybridPipelineCallback(MZIMappingCallback):
    """Maps and installs the chip at ``at_step`` and keeps what the summary reports of the stages in
    ``stages`` (:class:`HybridStages`).  Saves the pretrained model to ``pretrained_path`` first, so a
    failed mapping loses nothing."""

    def __init__(
        self,
        backend: PhotonicBackend,
        hw: HardwareConfig,
        at_step: int,
        env_id: str,
        states: np.ndarray,
        pretrained_path: Path,
        episodes: int = 5,
        seed: int = 0,
        verbose: int = 0,
    ) -> None:
        super().__init__(backend, at_step=at_step, verbose=verbose, **hw.calibration)
        self.hw = hw
        self.mode = hw.mode
        self.env_id, self.states, self.pretrained_path = env_id, states, pretrained_path
        self.episodes, self.seed = max(episodes, 1), seed
        self.stages = HybridStages()
        self.stagger = hw.layer_stagger  # steps between the mappings of the layers
        self.pending: list[int | None] = []  # the layers still to map, in order (None: the MZI layer)
        self.n_mapped = 0

    def settings_for(self, layer: Any, chip: PhotonicBackend) -> dict[str, Any]:
        """The callback's settings, with ``init='model'`` where an offset table is characterized and no
        trained phases give the start (a layer on tiles, one not trained hardware-aware)."""
        settings = super().settings_for(layer, chip)
        if settings.get("offsets") == "characterize" and not starts_from_phases(layer, chip):
            settings.setdefault("init", "model")
        return settings

    def resume(self, stages: HybridStages, pending: list[int | None], done: int) -> None:
        """Go on with a schedule that a checkpoint broke off: ``stages`` is its record, ``pending`` the
        layers not mapped yet, ``done`` how many were; each maps ``layer_stagger`` steps after the one
        before, counted from the first mapping's step, as in the run that began it."""
        self.stages, self.pending, self.n_mapped = stages, list(pending), done
        self.fired_at = stages.mapped_at_step  # the split is behind: _act does not run again

    def _on_step(self) -> bool:
        super()._on_step()
        if self.pending and self.num_timesteps - self.fired_at >= self.stagger * self.n_mapped:
            self._map_next(self.photonic)
            self.stages.save(self.pretrained_path.parent)
            self.logger.dump(self.num_timesteps)
        return True

    def _act(self) -> None:
        from sb3_photonic_snn.evaluation import episode_rewards

        model = self.photonic
        model.save(self.pretrained_path)
        self.stages.before_mapping = episode_rewards(model, self.env_id, self.episodes, self.seed)
        self.stages.pre_mapping_actions = model.predict(self.states, deterministic=True)[0]
        chip_settings(model, self.hw)
        self.pending = mapping_order(model, self.hw)
        self._map_next(model)  # the first layer at the split step; with layer_stagger the rest later
        while self.pending and not self.stagger:
            self._map_next(model)
        self.stages.after_mapping = episode_rewards(model, self.env_id, self.episodes, self.seed)
        self.stages.mapped_at_step = model.num_timesteps
        self.stages.save(self.pretrained_path.parent)
        self.logger.dump(model.num_timesteps)  # the calibration's figures, at the step of the mapping

    def _map_next(self, model: PhotonicSNNTD3) -> None:
        """The next layer in :func:`mapping_order`, mapped and installed: the MZI layer onto the
        pipeline's chip with its calibration settings (a phase layer starts from its phases), any other
        onto simulated chips of its own.  A layer other than the MZI layer, and the MZI layer when it is
        not first, gets a record in ``stages.other_layers`` / ``stages.mzi_mapped_at_step``; with
        ``layer_stagger`` each later mapping also records the reward right after it."""
        from sb3_photonic_snn.evaluation import episode_rewards

        layer, self.n_mapped = self.pending.pop(0), self.n_mapped + 1
        chip = self.backend if layer is None else make_layer_chip(model, self.hw, layer)
        settings = self.settings_for(model.hardware.slot(layer).module(), chip)
        r = model.map_to_chip(
            chip, install=self.mode, layer=layer, probe_states=self.probe_states, **settings
        )
        name = model.hardware.slot(layer).name
        if layer is None:
            self.result = r
            self.stages.mzi_mapped_at_step = model.num_timesteps
            if self.stagger and self.n_mapped > 1:
                self.stages.mzi_after_mapping = episode_rewards(model, self.env_id, self.episodes, self.seed)
        else:
            record = {
                "cosine": r.cosine,
                "measurements": r.n_measurements,
                "mapped_at_step": model.num_timesteps,
            }
            if self.stagger and self.n_mapped > 1:
                record["after_mapping"] = episode_rewards(model, self.env_id, self.episodes, self.seed)
            self.stages.other_layers[name] = record
        # one line per stage, whatever the verbosity
        print(f"step {model.num_timesteps}: mapped {name} on {chip!r}, cosine {r.cosine:.4f} after "
              f"{r.n_measurements} measurements; fine-tuning with it on the chip")  # fmt: skip


def probe_states(env_id: str, seed: int, n: int, env_kwargs: dict | None = None) -> np.ndarray:
    """``n`` states of a random-action walk from ``seed`` (the env's and the actions'): the fixed states
    the hardware metrics are measured on, the same in every process."""
    env = gym.make(env_id, **(env_kwargs or {}))
    obs, _ = env.reset(seed=seed + 2000)
    env.action_space.seed(seed + 2000)
    out = []
    for _ in range(n):
        out.append(obs)
        obs, _, term, trunc, _ = env.step(env.action_space.sample())
        if term or trunc:
            obs, _ = env.reset()
    return np.asarray(out, dtype=np.float32)
