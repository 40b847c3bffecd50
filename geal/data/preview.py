"""A picture of a dataset: one panel per sample, points coloured by the ground-truth score.

Uses matplotlib only (the data layer does not render with geal_splat; `geal render` does that).
Clouds are drawn y-up as they are stored, from a fixed 3/4 view.
"""
from pathlib import Path

import numpy as np

from geal.atomic import atomic_write


def pick_samples(dataset, count: int, seed: int = 0) -> list:
    """Indices of up to ``count`` samples covering as many (class, affordance) pairs as possible."""
    rng = np.random.default_rng(seed)
    by_pair = {}
    for index in rng.permutation(len(dataset)).tolist():
        by_pair.setdefault((dataset.entries[index][1], dataset.entries[index][2]), index)
    chosen = sorted(by_pair.values(), key=lambda i: (dataset.entries[i][1], dataset.entries[i][2]))
    return chosen[:count]


def save_preview(dataset, out_png, count: int = 12, seed: int = 0, columns: int = 4) -> Path:
    """Draw ``count`` samples of ``dataset`` into a PNG grid (written atomically).

    Args:
        dataset: an :class:`~geal.data.datasets.AffordanceDataset`.
        out_png: destination .png file.
        count: number of panels (>= 1).

    Returns:
        The PNG path.
    """
    if count < 1:
        raise ValueError(f"count must be >= 1, got {count}")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    indices = pick_samples(dataset, count, seed)
    rows = (len(indices) + columns - 1) // columns
    figure = plt.figure(figsize=(3.2 * columns, 3.4 * rows))
    for panel, index in enumerate(indices, start=1):
        sample = dataset[index]
        points, mask = sample["points"].numpy(), sample["mask"].numpy()
        axis = figure.add_subplot(rows, columns, panel, projection="3d")
        # matplotlib's vertical axis is z: plot (x, z, y) so the stored y-up stays up
        axis.scatter(points[:, 0], points[:, 2], points[:, 1], c=mask, s=1.5, cmap="viridis", vmin=0, vmax=1)
        axis.set_xlim(-1, 1), axis.set_ylim(-1, 1), axis.set_zlim(-1, 1)
        axis.view_init(elev=20, azim=30)
        axis.set_axis_off()
        question = sample["question"] if len(sample["question"]) <= 48 else sample["question"][:45] + "..."
        axis.set_title(f"{sample['object_class']} / {sample['affordance']}\n{question}", fontsize=8)
    figure.tight_layout()
    out_png = Path(out_png)
    with atomic_write(out_png, "wb") as handle:
        figure.savefig(handle, format="png", dpi=80)
    plt.close(figure)
    return out_png
