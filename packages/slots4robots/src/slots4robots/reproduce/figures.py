"""The report's matplotlib figures (PNG files in OUT/figures); each returns its path or None
when there is nothing to plot. The PCK-vs-blocks figure is tools/eval_localization.py's own."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only, no display
import matplotlib.pyplot as plt  # noqa: E402

from push_env.viz import save_video  # noqa: E402
from slots4robots.reproduce.paper import POLICY  # noqa: E402


def _save(fig, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _success_axes(ax, xlabel: str, ylabel: str = "success (%)",
                  legend: str | None = None) -> None:
    """The styling every success plot shares: a 0-100 axis, a light grid, a small legend."""
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_ylim(-2, 102)
    ax.grid(alpha=0.3)
    if legend is not None:
        ax.legend(fontsize=7, title=legend, title_fontsize=7)


def success_vs_demos(rows: list[dict], path: Path) -> Path | None:
    """Mean success over seeds against demonstrations, a +-std band; paper dashed."""
    if not rows:
        return None
    fig, ax = plt.subplots(figsize=(6, 3.8))
    reps = list(dict.fromkeys(r["representation"] for r in rows))
    for i, rep in enumerate(reps):
        mine = sorted((r["demonstrations"], 100 * r["mean"], 100 * r["std"]) for r in rows
                      if r["representation"] == rep)
        n, m, s = zip(*mine, strict=True)
        ax.plot(n, m, marker="o", color=f"C{i}", label=rep)
        ax.fill_between(n, [a - b for a, b in zip(m, s, strict=True)],
                        [a + b for a, b in zip(m, s, strict=True)], color=f"C{i}", alpha=0.2)
        if rep in POLICY:
            pn = sorted(POLICY[rep])
            ax.plot(pn, [POLICY[rep][k][0] for k in pn], ls="--", marker="x", color=f"C{i}",
                    alpha=0.6)
    ax.set_xscale("log")
    _success_axes(ax, "demonstrations", legend="ours (solid, ±std), paper (dashed)")
    return _save(fig, path)


def validation_curves(runs: list[dict], path: Path) -> Path | None:
    """Periodic-evaluation success during training, one line per policy run."""
    runs = [r for r in runs if r.get("validation_curve")]
    if not runs:
        return None
    fig, ax = plt.subplots(figsize=(6, 3.8))
    reps = list(dict.fromkeys(r["representation"] for r in runs))
    for run in runs:
        steps, rates = zip(*run["validation_curve"], strict=True)
        i = reps.index(run["representation"])
        label = run["representation"] if run is next(r for r in runs if r["representation"]
                                                     == run["representation"]) else None
        ax.plot(steps, [100 * v for v in rates], marker=".", color=f"C{i}", alpha=0.7,
                label=label)
    _success_axes(ax, "training step", "validation success (%)",
                  legend="one line per (demos, seed)")
    return _save(fig, path)


def slot_ablation(rows: list[dict], path: Path) -> Path | None:
    if not rows:
        return None
    fig, ax = plt.subplots(figsize=(5, 3.4))
    k = [r["slots"] for r in rows]
    m = [100 * r["mean"] for r in rows]
    s = [100 * r["std"] for r in rows]
    ax.errorbar(k, m, yerr=s, marker="o", capsize=3)
    ax.set_xticks(k)
    _success_axes(ax, "slots K")
    return _save(fig, path)


def rollout_gif(video: Path, path: Path, every: int = 2, max_frames: int = 100) -> Path | None:
    """An MP4 rollout as a GIF (every ``every``-th frame, at most ``max_frames``, played at
    the env's 10 Hz), which Markdown viewers show inline; None when the video is unreadable."""
    import imageio.v3 as iio

    try:
        frames = iio.imread(video)
    except (OSError, ValueError, RuntimeError):
        return None
    save_video(path, frames[::every][:max_frames], fps=max(1, 10 // every))
    return path
