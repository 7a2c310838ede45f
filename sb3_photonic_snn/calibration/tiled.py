"""Calibration of a layer on tiles: every tile mapped to its block in turn, through the protocol alone.

:func:`calibrate` is the one entry point the model uses: one chip goes to
:func:`~sb3_photonic_snn.calibration.spgd_calibrate`, a
:class:`~sb3_photonic_snn.photonics.tiles.TiledChip` to :func:`calibrate_tiles`.  No RL imports.
"""

from __future__ import annotations

import math
import time
import warnings
from typing import Any

import numpy as np
import torch as th

from sb3_photonic_snn.calibration.identify import calibrate_identified
from sb3_photonic_snn.calibration.result import CalibrationResult
from sb3_photonic_snn.calibration.spgd import far_below, spgd_calibrate
from sb3_photonic_snn.photonics.backend import PhotonicBackend, describe_backend
from sb3_photonic_snn.photonics.mesh import Topology
from sb3_photonic_snn.photonics.programming import cosine_similarity, program
from sb3_photonic_snn.photonics.tiles import TiledChip


def calibrate(backend: PhotonicBackend, target: np.ndarray, **settings: Any) -> CalibrationResult:
    """Map ``target`` onto ``backend``: a :class:`TiledChip` tile by tile (:func:`calibrate_tiles`),
    any other backend with :func:`spgd_calibrate` (``settings`` are its own), or, with
    ``init='identify'``, through a model identified from measurements first
    (:func:`~sb3_photonic_snn.calibration.identify.calibrate_identified`: a device with no known model).
    Given no ``init``, a device with neither a topology nor a phase law (:func:`has_model`) is
    identified; pass ``init='random'`` for the paper's SPGD from random voltages on it.

    :param backend: the chip, a ``TiledChip``, or any ``PhotonicBackend``.
    :param target: the matrix to realize, ``(n_outputs, n_inputs)``.
    :param settings: :func:`spgd_calibrate`'s settings (for every tile of a ``TiledChip``).
    """
    if isinstance(backend, TiledChip):
        return calibrate_tiles(backend, target, **settings)
    return _one_chip(backend, target, **settings)


def _one_chip(backend: PhotonicBackend, target: np.ndarray, **settings: Any) -> CalibrationResult:
    init = settings.get("init")
    if init is None and not has_model(backend, settings):
        init = settings["init"] = "identify"  # nothing to start from but measurements
    if isinstance(init, str) and init == "identify":  # init may be explicit voltages
        rest = {k: v for k, v in settings.items() if k != "init"}
        return calibrate_identified(backend, target, **rest)
    return spgd_calibrate(backend, target, **settings)


def has_model(backend: PhotonicBackend, settings: dict[str, Any]) -> bool:
    """Whether the package knows anything of how ``backend`` responds to its voltages: a mesh topology
    or a datasheet phase law, on the backend or in ``settings``.  Without either, :func:`calibrate`
    given no ``init`` identifies a model from measurements first.

    :param backend: the chip or device.
    :param settings: the calibration's settings (``topology=`` and ``phase_law=`` count too).
    """
    return any(
        settings.get(name) is not None or getattr(backend, name, None) is not None
        for name in ("topology", "phase_law")
    )


def tiled_ceiling(blocks: list[np.ndarray], ceilings: list[float]) -> float:
    """The best cosine a tiled layer reaches when block ``k`` reaches cosine ``ceilings[k]`` with its
    own gain: ``sqrt(sum_k c_k^2 |W_k|^2) / |W|`` (each block's best is its projection on what the tile
    can realize; the blocks are orthogonal pieces of ``W``).

    :param blocks: the layer's blocks ``W_k``, one per tile.
    :param ceilings: each block's ceiling ``c_k`` (a cosine).
    """
    norms = np.array([np.linalg.norm(b) for b in blocks])
    total = math.sqrt(float(np.sum(norms**2)))
    return float(math.sqrt(float(np.sum((np.asarray(ceilings) * norms) ** 2))) / total) if total else 0.0


def calibrate_tiles(
    tiled: TiledChip,
    target: np.ndarray,
    probe_inputs: np.ndarray | None = None,
    progress: Any = None,
    flag_below: float = 0.9,
    fill_padding: bool = True,
    **settings: Any,
) -> CalibrationResult:
    """Map ``target`` (the layer's out x in) onto ``tiled``: tile ``k`` is calibrated to its block with
    :func:`spgd_calibrate` (``settings``, the same for every tile), then the tiles' digital scales are
    set to each tile's gain over the layer's (the median of the tiles' gains).

    :param tiled: the tiles.
    :param target: the layer's weight, ``tiled.shape``.
    :param probe_inputs: for ``probe='data'``, the layer's real inputs (k, in); each tile gets its
        columns.
    :param progress: ``progress(step, cosine, measurements)`` as in ``spgd_calibrate``, over all tiles.
    :param flag_below: the fraction of the tiled ceiling (when every tile's is known) under which the
        result is flagged.
    :param fill_padding: fit the padding of a paper topology's edge tiles free (:func:`_completed`);
        False: calibrate them to the zero-padded blocks.
    :return: one :class:`CalibrationResult` for the layer: the tiles' voltages one after the other, the
        assembled equivalent, the layer's gain, the whole-layer cosine, ``ceiling`` (the tiled ceiling)
        and ``tiles``, one record per tile (its cosine, ceiling, measurements, stop, gain and scale).
        A tile whose backend fails ends the run: the tiles done so far are kept, the rest left as they
        were, and ``error`` says which tile failed.
    :param settings: :func:`spgd_calibrate`'s settings, the same for every tile (or ``init='identify'``).
    """
    t0 = time.perf_counter()
    target = np.asarray(target, dtype=np.float64)
    if target.shape != tiled.shape:
        raise ValueError(f"target has shape {target.shape}, but the tiled layer computes {tiled.shape}")
    blocks = [tiled.block(target, k) for k in range(tiled.n_tiles)]
    if any(not np.any(b) for b in blocks):
        empty = [k for k, b in enumerate(blocks) if not np.any(b)]
        raise ValueError(f"tiles {empty} have an all-zero block: a layer that needs no chip there")
    completed = [_completed(tiled, b, k) if fill_padding else (b, None) for k, b in enumerate(blocks)]
    results: list[CalibrationResult] = []
    error = None
    for k, (block, _) in enumerate(completed):
        done = sum(r.n_measurements for r in results)
        steps = sum(len(r.cosine_history) for r in results)
        tile_progress = None if progress is None else _shifted(progress, steps, done)
        inputs = None if probe_inputs is None else _tile_inputs(tiled, probe_inputs, k)
        r = _one_chip(tiled.tile(k), block, probe_inputs=inputs, progress=tile_progress, **settings)
        results.append(r)
        if r.error is not None:
            error = f"tile {list(tiled.tile_index(k))}: {r.error}"
            break
    ceilings = [c for _, c in completed]
    return _assemble(tiled, target, blocks, ceilings, results, error, flag_below, time.perf_counter() - t0)


def used_part(tiled: TiledChip, k: int) -> tuple[int, int]:
    """How many of tile ``k``'s outputs and inputs carry the layer (the rest pad the edge tiles)."""
    return tiled.layout.used(k)


def _completed(tiled: TiledChip, block: np.ndarray, k: int) -> tuple[np.ndarray, float | None]:
    """The target tile ``k`` is calibrated to, and the ceiling of its used part.

    An edge tile's padding is free: its inputs are always zero and its outputs are dropped.  Zeros there
    are a poor target for the paper topology (it cannot realize a block of zero columns: for a 16 x 16
    block with one used column the zero-padded block's ceiling is about 0.5-0.7, that of the column
    alone 1).  So, with a paper tile, the ideal chip is fitted to the used part alone
    (:func:`~sb3_photonic_snn.photonics.programming.program` with a ``mask``) and its padding copied into
    the target.  The ceiling returned is that fit's cosine on the used part (None for an unpadded tile, an
    svd tile, which realizes zero padding exactly, or a tile of unknown topology)."""
    used = tiled.layout.used_mask(k)
    topology = getattr(tiled.chips[0], "topology", None)
    if used.all() or not isinstance(topology, Topology) or topology.name != "paper":
        return block, None
    fit = program(block, topology, mask=used)
    ideal = fit.gain * topology.ideal_matrix(th.as_tensor(fit.phases)).numpy()
    target = np.where(used, block, ideal)
    return target, cosine_similarity(ideal[used], block[used])


def _shifted(progress: Any, steps: int, measurements: int) -> Any:
    return lambda it, cos, n: progress(steps + it, cos, measurements + n)


def _tile_inputs(tiled: TiledChip, inputs: np.ndarray, k: int) -> np.ndarray:
    x = np.asarray(inputs, dtype=np.float64)
    n, (_, j) = tiled.tile_n, tiled.tile_index(k)
    padded = np.zeros((len(x), tiled.grid[1] * n))
    padded[:, : tiled.shape[1]] = x
    return padded[:, j * n : (j + 1) * n]


def _assemble(
    tiled: TiledChip,
    target: np.ndarray,
    blocks: list[np.ndarray],
    used_ceilings: list[float | None],
    results: list[CalibrationResult],
    error: str | None,
    flag_below: float,
    wall_time_s: float,
) -> CalibrationResult:
    """The layer's result from its tiles' (tiles never reached keep their voltages and count zero)."""
    n_done = len(results)
    gains = np.array([r.gain for r in results])
    layer_gain = float(np.median(np.abs(gains))) if n_done else 0.0
    scales = np.ones(tiled.n_tiles)
    if layer_gain > 0:
        scales[:n_done] = gains / layer_gain
    tiled.scales = scales
    voltages = tiled.split_voltages(tiled.get_voltages())
    equivalents = [np.zeros_like(b) for b in blocks]
    for k, r in enumerate(results):
        voltages[k], equivalents[k] = r.voltages, r.equivalent
    tiled.set_voltages(np.concatenate(voltages))
    equivalent = tiled.assemble(equivalents)
    # an edge tile's ceiling is its used part's (the layer's cosine is on the used parts alone)
    ceilings = [r.ceiling if c is None else c for r, c in zip(results, used_ceilings, strict=False)]
    known = n_done == tiled.n_tiles and all(c is not None for c in ceilings)
    history, measured, offset = [], [], 0
    for r in results:
        history += r.cosine_history
        measured += [offset + m for m in r.measurements_history]
        offset += r.n_measurements
    result = CalibrationResult(
        voltages=tiled.get_voltages(),
        equivalent=equivalent,
        gain=layer_gain,
        cosine=cosine_similarity(equivalent, target),
        cosine_history=history,
        nmse_history=[1.0 - c * c for c in history],
        measurements_history=measured,
        n_measurements=offset,
        wall_time_s=wall_time_s,
        seed=results[0].seed if results else 0,
        backend=describe_backend(tiled),
        settings={**(results[0].settings if results else {}), "tiled": True},
        error=error,
        read_noise_std=_layer_noise(tiled, results),
        stop="error" if error else "every tile",
        ceiling=tiled_ceiling(blocks, ceilings) if known else None,
        tiles=[_tile_record(tiled, k, r, scales[k], blocks[k], ceilings[k]) for k, r in enumerate(results)],
    )
    result.warning = far_below(result, flag_below)
    if result.warning is not None:
        warnings.warn(result.warning, UserWarning, stacklevel=3)
    return result


def _tile_record(
    tiled: TiledChip, k: int, r: CalibrationResult, scale: float, block: np.ndarray, ceiling: float | None
) -> dict[str, Any]:
    """Tile ``k``'s figures; its cosine and ceiling are on the part of the block the layer uses."""
    rows, cols = used_part(tiled, k)
    used = (slice(0, rows), slice(0, cols))
    return {
        "tile": list(tiled.tile_index(k)),
        "cosine": r.cosine
        if (rows, cols) == block.shape
        else cosine_similarity(r.equivalent[used], block[used]),
        "ceiling": ceiling,
        "n_measurements": r.n_measurements,
        "stop": r.stop,
        "gain": r.gain,
        "scale": float(scale),
        "wall_time_s": r.wall_time_s,
        "warning": r.warning,
    }


def _layer_noise(tiled: TiledChip, results: list[CalibrationResult]) -> list[float] | None:
    """Each layer output's read-noise std: the tiles of its row of blocks add their noise in quadrature."""
    if len(results) < tiled.n_tiles or any(r.read_noise_std is None for r in results):
        return None
    n = tiled.tile_n
    var = np.zeros(tiled.grid[0] * n)
    for k, r in enumerate(results):
        i, _ = tiled.tile_index(k)
        var[i * n : (i + 1) * n] += np.asarray(r.read_noise_std) ** 2
    return np.sqrt(var[: tiled.shape[0]]).tolist()
