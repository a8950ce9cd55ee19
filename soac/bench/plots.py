"""Paper-style figures: per-sensor box plots on a log scale with the initial error in red,
and the throughput bar chart."""

from __future__ import annotations

from pathlib import Path

import matplotlib
import matplotlib.ticker

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from soac.bench.throughput import Throughput
from soac.evaluate import SensorError

COLORS = {"soac": "#2e8b57", "moisst": "#ff8c00"}
AXES = (
    ("rotation_deg", "rotation (°)"),
    ("translation_cm", "translation (cm)"),
    ("time_ms", "time offset (ms)"),
)


def box_plots(
    runs: dict[str, list[dict[str, SensorError]]], initial: SensorError, out: Path
) -> Path:
    methods = list(runs)
    sensors = sorted({sid for rs in runs.values() for run in rs for sid in run})
    fig, axes = plt.subplots(1, 3, figsize=(4.2 * 3, 3.6), dpi=110)
    width = 0.8 / max(len(methods), 1)
    for ax, (attr, label) in zip(axes, AXES, strict=True):
        for m_i, method in enumerate(methods):
            data = [
                [max(getattr(run[sid], attr), 1e-4) for run in runs[method] if sid in run]
                for sid in sensors
            ]
            pos = [i + (m_i - (len(methods) - 1) / 2) * width for i in range(len(sensors))]
            bp = ax.boxplot(
                data,
                positions=pos,
                widths=width * 0.9,
                patch_artist=True,
                whis=1.5,
                showfliers=True,
            )
            for patch in bp["boxes"]:
                patch.set_facecolor(COLORS.get(method, "#888888"))
                patch.set_alpha(0.8)
            ax.plot([], [], color=COLORS.get(method, "#888888"), lw=6, label=method)
        ax.axhline(getattr(initial, attr), color="red", lw=1.2, label="initial error")
        ax.set_yscale("log")
        ax.set_xticks(range(len(sensors)))
        ax.set_xticklabels(sensors, rotation=20, fontsize=7)
        ax.set_ylabel(label)
        ax.grid(True, which="both", axis="y", alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)
    return out


def throughput_plot(results: list[Throughput], out: Path) -> Path:
    fig, ax = plt.subplots(figsize=(6, 2.6), dpi=110)
    names = [r.encoding for r in results]
    vals = [r.rays_per_s for r in results]
    bars = ax.barh(names, vals, color=["#2e8b57", "#4169e1"][: len(vals)])
    for b, v in zip(bars, vals, strict=True):
        ax.text(v, b.get_y() + b.get_height() / 2, f" {v:,.0f} rays/s", va="center", fontsize=8)
    ax.set_xlabel(f"training rays/s (forward + backward + Adam), {results[0].device}")
    ax.set_xlim(0, max(vals) * 1.35)
    ax.xaxis.set_major_locator(matplotlib.ticker.MaxNLocator(4))
    ax.xaxis.set_major_formatter(matplotlib.ticker.FuncFormatter(lambda v, _: f"{v:,.0f}"))
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)
    return out
