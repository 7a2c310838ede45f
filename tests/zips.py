"""Copies of a model zip with entries dropped or replaced: the damaged and crafted files the tests feed
to the loaders."""

from __future__ import annotations

import zipfile
from collections.abc import Collection
from pathlib import Path


def rewrite(src: Path, dst: Path, drop: Collection[str] = (), replace: dict | None = None) -> Path:
    """``src`` copied to ``dst`` without the entries ``drop`` and with ``replace``'s bytes for its
    entries (each kept entry's zip metadata as it was)."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for item in zin.infolist():
            if item.filename not in drop:
                zout.writestr(item, (replace or {}).get(item.filename, zin.read(item.filename)))
    return dst
