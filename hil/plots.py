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


def plot_compare(a: dict, b: dict, labels: tuple[str, str], path: Path) -> Path:
    """Two runs overlaid (left) and B - A (right), over their common samples.

    Rows: end-point error p_d - p per axis (mm), each fictitious-joint angle (mrad), each joint
    torque (N m). The right column shows the same quantity's difference B - A (for the end-point:
    p_B - p_A, the end-point itself).
    """
    n = min(len(a["t"]), len(b["t"]))
    t = np.asarray(a["t"], dtype=float)[:n]

    def cols(run, key):
        values = np.asarray(run[key], dtype=float)
        return values.reshape(len(values), -1)[:n]

    err_a = 1000.0 * (cols(a, "pd") - cols(a, "p"))[:, :2]
    err_b = 1000.0 * (cols(b, "pd") - cols(b, "p"))[:, :2]
    dp = 1000.0 * (cols(b, "p") - cols(a, "p"))[:, :2]
    eps_a, eps_b = 1000.0 * cols(a, "eps"), 1000.0 * cols(b, "eps")
    tau_a, tau_b = cols(a, "tau"), cols(b, "tau")
    rows = [(f"$e_{axis}$ (mm)", err_a[:, i], err_b[:, i], f"$p_{axis}$ B - A (mm)", dp[:, i])
            for i, axis in enumerate("xy")]
    rows += [(f"$\\varepsilon_{j + 1}$ (mrad)", eps_a[:, j], eps_b[:, j],
              f"$\\varepsilon_{j + 1}$ B - A (mrad)", eps_b[:, j] - eps_a[:, j])
             for j in range(eps_a.shape[1])]
    rows += [(f"$\\tau_{j + 1}$ (N m)", tau_a[:, j], tau_b[:, j],
              f"$\\tau_{j + 1}$ B - A (N m)", tau_b[:, j] - tau_a[:, j])
             for j in range(tau_a.shape[1])]
    fig, axes = plt.subplots(len(rows), 2, figsize=(10.0, 1.9 * len(rows) + 0.6),
                             sharex=True, squeeze=False)
    for (label, va, vb, dlabel, dv), (ax, ax_d) in zip(rows, axes, strict=True):
        ax.plot(t, va, "k-", lw=1.0, label=labels[0])
        ax.plot(t, vb, "C3--", lw=1.0, label=labels[1])
        ax.set_ylabel(label)
        ax_d.plot(t, dv, "C0-", lw=1.0)
        ax_d.axhline(0.0, color="0.6", lw=0.6)
        ax_d.set_ylabel(dlabel)
        for axis in (ax, ax_d):
            axis.axvline(4.0, color="0.85", lw=0.8, zorder=0)
            axis.grid(True, lw=0.3)
    axes[0, 0].legend(loc="best", fontsize=8)
    axes[0, 0].set_title("overlaid", fontsize=10)
    axes[0, 1].set_title(f"difference {labels[1]} - {labels[0]}", fontsize=10)
    for ax in axes[-1]:
        ax.set_xlabel("t (s)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_sweep(entries: list[dict], threshold_mm: float, path: Path) -> Path:
    """Word-length sweep: end-point deviation from float (log scale) and saturations per W.

    ``entries``: dicts with ``bits``, ``deviation_max_mm``, ``saturations_total`` and ``broken``
    (a reason string or None); broken word lengths are drawn in red.
    """
    entries = sorted(entries, key=lambda e: e["bits"])
    bits = np.array([e["bits"] for e in entries])
    deviation = np.array([e["deviation_max_mm"] if e["deviation_max_mm"] is not None
                          else np.nan for e in entries], dtype=float)
    floor = 1e-6
    shown = np.clip(deviation, floor, None)
    broken = np.array([bool(e["broken"]) for e in entries])
    sats = np.array([e["saturations_total"] for e in entries])
    fig, (ax_d, ax_s) = plt.subplots(2, 1, figsize=(6.5, 6.0), sharex=True)
    ax_d.semilogy(bits, shown, "k-", lw=1.0)
    ax_d.semilogy(bits[~broken], shown[~broken], "ko", label="holds")
    if broken.any():
        ax_d.semilogy(bits[broken], shown[broken], "o", color="C3", label="breaks")
    for e, w, d in zip(entries, bits, shown, strict=True):
        if e.get("diverged_at") is not None:
            ax_d.annotate(f"diverged\n{e['diverged_at']:.2f} s", (w, d), fontsize=7,
                          ha="center", va="top", xytext=(0, -6), textcoords="offset points")
    ax_d.axhline(threshold_mm, color="C3", lw=0.8, ls=":", label=f"{threshold_mm:g} mm")
    ax_d.set_ylabel("max end-point deviation\nfrom float (mm)")
    ax_d.set_title("fixed-point adaptive controller vs float", fontsize=10)
    ax_d.legend(loc="best", fontsize=8)
    colours = ["C3" if b else "0.4" for b in broken]
    ax_s.bar(bits, sats, width=1.2, color=colours)
    for w, s in zip(bits, sats, strict=True):
        ax_s.annotate(str(int(s)), (w, s), ha="center", va="bottom", fontsize=8)
    ax_s.set_ylabel("saturations")
    ax_s.set_xlabel("word length (bits)")
    ax_s.set_xticks(bits)
    for ax in (ax_d, ax_s):
        ax.grid(True, lw=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
