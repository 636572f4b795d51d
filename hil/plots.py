"""Figures in the style of the paper's Figs. 3-7: tracking error and fictitious-joint angle."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def _twin_percent_axis(ax, radius: float) -> None:
    """A right-hand axis in % of the path radius for an axis in mm."""
    secondary = ax.secondary_yaxis(
        "right", functions=(lambda mm: 100.0 * mm / (1000.0 * radius),
                            lambda pct: pct * 1000.0 * radius / 100.0))
    secondary.set_ylabel("% of radius")


def plot_run(run: dict, radius: float, title: str, path: Path) -> Path:
    """Two panels: (a) e_x solid, e_y dotted (mm and % of radius); (b) fictitious joint (mrad)."""
    t, error = run["t"], (run["pd"] - run["p"])[:, :2] * 1000.0
    eps = np.asarray(run["eps"]).reshape(len(t), -1) * 1000.0
    fig, (ax_e, ax_d) = plt.subplots(2, 1, figsize=(7.0, 6.0), sharex=True)
    ax_e.plot(t, error[:, 0], "k-", lw=1.0, label="$e_x^p$")
    ax_e.plot(t, error[:, 1], "k:", lw=1.2, label="$e_y^p$")
    ax_e.axvline(4.0, color="0.8", lw=0.8)
    ax_e.set_ylabel("tracking error (mm)")
    ax_e.set_title(f"(a) tracking error: {title}", fontsize=10)
    ax_e.legend(loc="best", fontsize=8)
    _twin_percent_axis(ax_e, radius)
    for j in range(eps.shape[1]):
        ax_d.plot(t, eps[:, j], lw=1.0, label=f"$\\varepsilon_{j + 1}$")
    ax_d.axvline(4.0, color="0.8", lw=0.8)
    ax_d.set_xlabel("t (s)")
    ax_d.set_ylabel("fictitious joint (mrad)")
    ax_d.set_title("(b) fictitious joint displacement", fontsize=10)
    if eps.shape[1] > 1:
        ax_d.legend(loc="best", fontsize=8)
    for ax in (ax_e, ax_d):
        ax.grid(True, lw=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_paths(runs: dict[str, dict], path: Path) -> Path:
    """The desired circle and the end-point path of every run (Fig. 2)."""
    fig, ax = plt.subplots(figsize=(5.5, 5.5))
    first = next(iter(runs.values()))
    ax.plot(first["pd"][:, 0], first["pd"][:, 1], "k--", lw=1.0, label="desired")
    for name, run in runs.items():
        ax.plot(run["p"][:, 0], run["p"][:, 1], lw=1.0, label=name)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.grid(True, lw=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
