"""A planner's tree or roadmap, its plan and the walked path over the maze, as a PNG (for MLflow)."""

from __future__ import annotations

from pathlib import Path

import torch

from envs.grid_maze import wall_rectangles


def plan_figure(walls: torch.Tensor, data, start: torch.Tensor, waypoints: torch.Tensor, trajectory: torch.Tensor | None,
                success: bool | None, path: str | Path, title: str = "", to_cells=None) -> Path:
    """Drawn over the maze's cells; ``to_cells`` maps positions in G to (row, col) cell coordinates
    (None: G is in cells, as in the point maze; metres -> cells for the ant)."""
    cells = to_cells if to_cells is not None else (lambda g: g)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection
    from matplotlib.patches import Rectangle

    fig, ax = plt.subplots(figsize=(5, 5))
    for r0, c0, r1, c1 in wall_rectangles(walls.cpu()).tolist():
        ax.add_patch(Rectangle((c0, r0), c1 - c0, r1 - r0, color="0.35"))
    nodes = cells(data.nodes[:, :2].cpu().float())
    if len(data.edges):
        seg = nodes[data.edges.cpu()][..., [1, 0]].numpy()
        ax.add_collection(LineCollection(seg, colors="tab:blue", linewidths=0.5, alpha=0.5))
    if len(nodes):
        ax.scatter(nodes[:, 1], nodes[:, 0], s=3, c="tab:blue")
    if data.rejected is not None and len(data.rejected):
        rej = cells(data.rejected[:, :2].cpu().float())
        ax.scatter(rej[:, 1], rej[:, 0], s=4, c="tab:orange", marker="x", label="rejected")
    plan = cells(torch.cat([start[None, :2].cpu(), waypoints[:, :2].cpu()]).float())
    ax.plot(plan[:, 1], plan[:, 0], "-o", color="gold", markersize=3, label="plan")
    if trajectory is not None:
        trajectory = cells(trajectory[:, :2].cpu().float())
        ax.plot(trajectory[:, 1], trajectory[:, 0], color="tab:green" if success else "tab:red", label="walked")
    ax.plot([plan[0, 1]], [plan[0, 0]], "o", color="tab:green", markersize=8)
    ax.plot([plan[-1, 1]], [plan[-1, 0]], "*", color="magenta", markersize=12)
    n_rows, n_cols = walls.shape
    ax.set_xlim(0, n_cols)
    ax.set_ylim(n_rows, 0)
    ax.set_aspect("equal")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
