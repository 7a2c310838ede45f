"""Matplotlib figures shared by the CLIs and benchmarks (headless: the Agg backend)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt


def similarity_curve(
    curves: dict[str, tuple[list[int], list[float]]], path: str | Path, xlabel: str, title: str
) -> Path:
    """Cosine similarity against iterations or measurements, one line per label."""
    fig, ax = plt.subplots(figsize=(7, 4.2))
    for label, (x, y) in curves.items():
        ax.plot(x, y, label=label, lw=1.4)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("cosine similarity")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    if len(curves) > 1:
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return Path(path)
