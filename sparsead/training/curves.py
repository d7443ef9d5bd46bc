"""The training curve as a PNG: every loss term per step, and validation L2 per check."""

from __future__ import annotations

from pathlib import Path


def plot_training_curves(history: list[dict], validation: list[dict], path: str | Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_loss, ax_val) = plt.subplots(1, 2, figsize=(13, 4.5))
    steps = [h["step"] for h in history]
    terms = [k for k in history[0] if k not in ("step", "lr", "epoch")] if history else []
    colors = plt.cm.tab20.colors  # 16+ loss terms: tab10 would repeat colours
    for i, k in enumerate(terms):
        ax_loss.plot(steps, [h[k] for h in history], label=k, lw=2.0 if k == "total" else 1.0,
                     color="black" if k == "total" else colors[i % len(colors)])
    ax_loss.set_yscale("log")
    ax_loss.set_xlabel("step")
    ax_loss.set_ylabel("weighted loss term")
    ax_loss.legend(fontsize=7, ncol=2)
    ax_loss.set_title("training loss terms")
    for key, style in (("l2_avg__running_mean", "-o"), ("l2_avg__per_step", "-s"), ("l2_3s__per_step", "--^")):
        if validation and key in validation[0]:
            ax_val.plot([v["step"] for v in validation], [v[key] for v in validation], style, label=key)
    ax_val.set_xlabel("step")
    ax_val.set_ylabel("open-loop L2 (m), validation split")
    ax_val.legend(fontsize=8)
    ax_val.set_title("validation L2")
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
