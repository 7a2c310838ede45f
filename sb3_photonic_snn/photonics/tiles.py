"""A linear layer of any shape on N x N chips: a grid of tiles behind the backend protocol.

A weight ``W`` (out x in) is cut into blocks of the tile size N (the last row and column of blocks
zero-padded), and block ``(i, j)`` runs on tile ``(i, j)``: the layer's output rows ``i`` collect
``s_ij * tile_ij.measure(x[cols j])``, summed over ``j`` electronically, as tiled photonic accelerators
do.  ``s_ij`` is a digital scale per tile, set by the tiled calibration
(:func:`~sb3_photonic_snn.calibration.calibrate_tiles`) to the tile's own gain over the layer's, so one
gain fits the whole layer.  Two ways to hold the tiles:

* :meth:`TiledChip.of_chips`: several chips, one tile each (they compute at once);
* :meth:`TiledChip.reprogrammed`: one chip, reprogrammed with each tile's voltages in turn
  (``reprogram_s`` per tile, heaters' settling included); static mode only: a live forward would
  reprogram the chip once per tile per call.

``TiledChip`` is itself a :class:`~sb3_photonic_snn.photonics.PhotonicBackend` (the voltages of all tiles
in one vector, tile by tile, row-major), so it goes wherever one chip goes.  No RL imports.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
import torch as th

from sb3_photonic_snn.photonics.backend import PhotonicBackend, describe_backend

REPROGRAM_S = 100e-6  # one reprogramming of a thermo-optic chip, settling included (tens of us: docs)


class TileGrid:
    """The geometry of a (out x in) layer cut into N x N blocks (the last row and column of blocks
    zero-padded), row-major: what a :class:`TiledChip` and a tiled phase layer share.  Its methods take
    numpy arrays and torch tensors alike.

    :param shape: the layer's ``(out, in)``.
    :param n: the tile size N.
    """

    def __init__(self, shape: tuple[int, int], n: int) -> None:
        out_dim, in_dim = (int(s) for s in shape)
        if out_dim < 1 or in_dim < 1:
            raise ValueError(f"a tiled layer needs a shape (out, in) of positive sizes, got {shape}")
        self.shape, self.tile_n = (out_dim, in_dim), int(n)
        self.grid = (math.ceil(out_dim / n), math.ceil(in_dim / n))

    @property
    def n_tiles(self) -> int:
        return self.grid[0] * self.grid[1]

    def tile_index(self, k: int) -> tuple[int, int]:
        return divmod(k, self.grid[1])

    def used(self, k: int) -> tuple[int, int]:
        """How many of tile ``k``'s outputs and inputs carry the layer (the rest pad the edge tiles)."""
        (i, j), n = self.tile_index(k), self.tile_n
        return min(n, self.shape[0] - i * n), min(n, self.shape[1] - j * n)

    def used_mask(self, k: int) -> np.ndarray:
        """Tile ``k``'s N x N block: True where it carries the layer, False on its padding."""
        rows, cols = self.used(k)
        mask = np.zeros((self.tile_n, self.tile_n), dtype=bool)
        mask[:rows, :cols] = True
        return mask

    def block(self, w: np.ndarray, k: int) -> np.ndarray:
        """Tile ``k``'s N x N block of a matrix of the layer's shape, zero-padded at the edges."""
        i, j = self.tile_index(k)
        n = self.tile_n
        return self.padded(w)[i * n : (i + 1) * n, j * n : (j + 1) * n]

    def blocks(self, w: Any) -> Any:
        """Every tile's block of ``w`` at once, ``(n_tiles, N, N)`` (a torch tensor for a tensor)."""
        (rows, cols), n = self.grid, self.tile_n
        return self.padded(w).reshape(rows, n, cols, n).swapaxes(1, 2).reshape(rows * cols, n, n)

    def padded(self, w: Any) -> Any:
        """``w`` (the layer's shape) zero-padded to the grid's."""
        (rows, cols), n = self.grid, self.tile_n
        if isinstance(w, th.Tensor):
            return th.nn.functional.pad(w, (0, cols * n - w.shape[1], 0, rows * n - w.shape[0]))
        full = np.zeros((rows * n, cols * n), dtype=np.result_type(w, np.float64))
        full[: self.shape[0], : self.shape[1]] = w
        return full

    def assemble(self, blocks: Any) -> Any:
        """The layer's matrix from one N x N block per tile (the inverse of :meth:`blocks`): an array
        for a list of arrays, a tensor for a ``(n_tiles, N, N)`` tensor."""
        (rows, cols), n = self.grid, self.tile_n
        stacked = blocks if isinstance(blocks, th.Tensor) else np.asarray(blocks, dtype=np.float64)
        full = stacked.reshape(rows, cols, n, n).swapaxes(1, 2).reshape(rows * n, cols * n)
        return full[: self.shape[0], : self.shape[1]]


class TiledChip:
    """A (out x in) layer on a grid of N x N tiles; see the module docstring.

    :param tiles: one backend per tile, row-major over the grid (``ceil(out/N)`` rows of ``ceil(in/N)``),
        or a single backend reprogrammed for every tile (``reprogram=True``).
    :param shape: the layer's ``(out, in)``.
    :param reprogram: whether ``tiles`` is one chip reprogrammed per tile.
    :param reprogram_s: seconds per reprogramming of that chip (its settling included), for the latency.
    """

    def __init__(
        self,
        tiles: list[PhotonicBackend],
        shape: tuple[int, int],
        reprogram: bool = False,
        reprogram_s: float = REPROGRAM_S,
    ) -> None:
        first = tiles[0]
        n = first.n_inputs
        if any(t.n_inputs != n or t.n_outputs != n for t in tiles):
            raise ValueError("every tile must be a square chip of one size (n_inputs == n_outputs == N)")
        self.layout = TileGrid(shape, n)
        self.tile_n, self.shape, self.grid = n, self.layout.shape, self.layout.grid
        out_dim, in_dim = self.shape
        count = self.layout.n_tiles
        if reprogram and len(tiles) != 1:
            raise ValueError("a reprogrammed layer runs on one chip: pass exactly one backend")
        if not reprogram and len(tiles) != count:
            raise ValueError(
                f"a {out_dim}x{in_dim} layer on {n}x{n} tiles needs {count} chips, got {len(tiles)}"
            )
        if not (reprogram_s >= 0 and math.isfinite(reprogram_s)):
            raise ValueError(f"reprogram_s must be a finite number >= 0, got {reprogram_s}")
        self.chips, self.reprogram, self.reprogram_s = list(tiles), reprogram, float(reprogram_s)
        self.static_only = reprogram
        self.scales = np.ones(count)
        per = first.n_controls
        # one chip reprogrammed: the voltage table of each tile, programmed when that tile computes
        found = np.asarray(first.get_voltages(), dtype=np.float64)
        self._tables = [found.copy() for _ in range(count)] if reprogram else []
        self._per = [per] * count if reprogram else [t.n_controls for t in tiles]
        self.reprogrammings = 0

    # --- building -------------------------------------------------------------------------------------

    @staticmethod
    def of_chips(shape: tuple[int, int], make: Callable[[int], PhotonicBackend], n: int) -> TiledChip:
        """Several chips, tile ``k`` (row-major) being ``make(k)``; ``n`` is the tile size."""
        rows, cols = math.ceil(shape[0] / n), math.ceil(shape[1] / n)
        return TiledChip([make(k) for k in range(rows * cols)], shape)

    @staticmethod
    def reprogrammed(
        chip: PhotonicBackend, shape: tuple[int, int], reprogram_s: float = REPROGRAM_S
    ) -> TiledChip:
        """One chip reprogrammed with each tile's voltages in turn (static mode only)."""
        return TiledChip([chip], shape, reprogram=True, reprogram_s=reprogram_s)

    # --- the grid -------------------------------------------------------------------------------------

    @property
    def n_tiles(self) -> int:
        return self.layout.n_tiles

    def tile_index(self, k: int) -> tuple[int, int]:
        return self.layout.tile_index(k)

    def tile(self, k: int) -> PhotonicBackend:
        """The backend that computes tile ``k``, programmed with tile ``k``'s voltages."""
        if self.reprogram:
            self._program(k)
            return self.chips[0]
        return self.chips[k]

    def block(self, w: np.ndarray, k: int) -> np.ndarray:
        """Tile ``k``'s N x N block of a matrix of the layer's shape (:meth:`TileGrid.block`)."""
        return self.layout.block(w, k)

    def assemble(self, blocks: list[np.ndarray]) -> np.ndarray:
        """The layer's matrix from one N x N block per tile (:meth:`TileGrid.assemble`)."""
        return self.layout.assemble(blocks)

    def split_voltages(self, v: np.ndarray) -> list[np.ndarray]:
        """A voltage vector of the whole layer as one array per tile."""
        return np.split(np.asarray(v, dtype=np.float64), np.cumsum(self._per)[:-1])

    def _program(self, k: int) -> None:
        chip = self.chips[0]
        if not np.array_equal(chip.get_voltages(), self._tables[k]):
            chip.set_voltages(self._tables[k])
            self.reprogrammings += 1

    # --- the backend protocol -------------------------------------------------------------------------

    @property
    def n_inputs(self) -> int:
        return self.shape[1]

    @property
    def n_outputs(self) -> int:
        return self.shape[0]

    @property
    def n_controls(self) -> int:
        return int(sum(self._per))

    @property
    def voltage_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        bounds = [self.chips[0 if self.reprogram else k].voltage_bounds for k in range(self.n_tiles)]
        return np.concatenate([b[0] for b in bounds]), np.concatenate([b[1] for b in bounds])

    def set_voltages(self, v: np.ndarray) -> None:
        v = np.asarray(v, dtype=np.float64)
        if v.shape != (self.n_controls,):
            raise ValueError(f"expected {self.n_controls} voltages (all tiles), got shape {v.shape}")
        lo, hi = self.voltage_bounds
        if np.any(v < lo) or np.any(v > hi):
            raise ValueError("voltages outside the bounds")
        for k, part in enumerate(self.split_voltages(v)):
            if self.reprogram:
                self._tables[k] = part.copy()
            else:
                self.chips[k].set_voltages(part)

    def get_voltages(self) -> np.ndarray:
        if self.reprogram:
            return np.concatenate(self._tables)
        return np.concatenate([np.asarray(c.get_voltages(), dtype=np.float64) for c in self.chips])

    def measure(self, x: np.ndarray | th.Tensor) -> np.ndarray:
        """``(batch, in)`` inputs to ``(batch, out)`` readings: every tile's block, scaled and summed."""
        x = np.asarray(x.detach().cpu().numpy() if isinstance(x, th.Tensor) else x, dtype=np.float64)
        x = x.reshape(-1, self.shape[1])
        n, (rows, cols) = self.tile_n, self.grid
        padded = np.zeros((len(x), cols * n))
        padded[:, : self.shape[1]] = x
        out = np.zeros((len(x), rows * n))
        for k in range(self.n_tiles):
            i, j = self.tile_index(k)
            reading = np.asarray(self.tile(k).measure(padded[:, j * n : (j + 1) * n]), dtype=np.float64)
            out[:, i * n : (i + 1) * n] += self.scales[k] * reading
        return out[:, : self.shape[0]]

    def heater_powers_w(self) -> np.ndarray:
        """Each tile's heater powers at its voltages (tiles that report them), tile by tile."""
        powers = []
        for k in range(self.n_tiles):
            chip = self.tile(k)
            if not hasattr(chip, "heater_powers_w"):
                raise AttributeError("heater_powers_w")
            powers.append(np.asarray(chip.heater_powers_w(), dtype=np.float64))
        return np.concatenate(powers)

    def describe(self) -> dict[str, Any]:
        """JSON-ready: the grid, the scales, and every chip's own description."""
        return {
            "backend": "TiledChip",
            "n_inputs": self.n_inputs,
            "n_outputs": self.n_outputs,
            "n_controls": self.n_controls,
            "tile_n": self.tile_n,
            "grid": list(self.grid),
            "reprogram": self.reprogram,
            "reprogram_s": self.reprogram_s,
            "scales": self.scales.tolist(),
            "chips": [describe_backend(c) for c in self.chips],
        }

    @staticmethod
    def from_description(
        desc: dict[str, Any], rebuild: Callable[[dict[str, Any]], PhotonicBackend]
    ) -> TiledChip:
        """The tiled layer of :meth:`describe`, each chip rebuilt by ``rebuild(its description)``."""
        chips = [rebuild(d) for d in desc["chips"]]
        shape = (int(desc["n_outputs"]), int(desc["n_inputs"]))
        reprogram, seconds = bool(desc.get("reprogram", False)), float(desc.get("reprogram_s", REPROGRAM_S))
        tiled = TiledChip(chips, shape, reprogram, seconds)
        scales = np.asarray(desc.get("scales", np.ones(tiled.n_tiles)), dtype=np.float64)
        if scales.shape != (tiled.n_tiles,) or not np.all(np.isfinite(scales)):
            raise ValueError(f"a tiled chip's description needs {tiled.n_tiles} finite scales")
        tiled.scales = scales
        return tiled

    def __repr__(self) -> str:
        how = "one chip reprogrammed" if self.reprogram else f"{self.n_tiles} chips"
        grid = f"{self.grid[0]}x{self.grid[1]} tiles of {self.tile_n}"
        return f"TiledChip({self.shape[0]}x{self.shape[1]} on {grid}, {how})"
