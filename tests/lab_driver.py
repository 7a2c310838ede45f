"""The factory the command line names for a lab's own chip driver (``--backend lab_driver:make_chip``):
a :class:`fakes.LabChip` (not an MZI mesh and not a ``SimulatedChip``; ``LabChip`` is importable from here
too).  Every chip it builds is kept in ``BUILT``."""

from __future__ import annotations

from fakes import LabChip

__all__ = ["BUILT", "LabChip", "make_chip"]

BUILT: list[LabChip] = []


def make_chip() -> LabChip:
    chip = LabChip()
    BUILT.append(chip)
    return chip
