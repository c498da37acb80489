"""The loss curves of a training run (``loss.png``)."""

from __future__ import annotations

from pushsort_jax import files


def plot_history(path: str, history: list[dict], title: str, keys=("train_loss", "val_loss")) -> None:
    """Write the loss curves of ``history`` (one dict per epoch) as a PNG, atomically."""
    from pushsort_jax.show import figure

    fig = figure(5, 3.5)
    ax = fig.add_subplot()
    epochs = [row["epoch"] for row in history]
    for key in keys:
        values = [row.get(key) for row in history]
        if any(v is not None for v in values):
            ax.plot(epochs, values, marker="o", label=key.replace("_", " "))
    baseline = history[-1].get("baseline_val_loss") if history else None
    if baseline is not None:
        ax.axhline(baseline, ls="--", c="0.5", label="baseline (val)")
    floor = history[-1].get("floor_val_loss") if history else None
    if floor is not None:  # the policy run's: the targets' entropy, the least cross-entropy there is
        ax.axhline(floor, ls=":", c="0.3", label="floor (val): targets' entropy")
    ax.set_xlabel("epoch")
    ax.set_ylabel("loss")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    files.save_figure(path, fig, format="png", dpi=100)
