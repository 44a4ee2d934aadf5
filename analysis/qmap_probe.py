"""Q-maps (paper section VI-A, Fig. 3): every layer's Q for one goal over a grid of states.

For a goal g and each grid point p (in G), layer i's value is ``Q_i(f_{G->S}(p), g_i, pi_i(f_{G->S}(p), g_i))``
with ``g_i`` the goal in layer i's goal space: one batched forward pass per layer. Brighter (closer
to 0) where the layer thinks the goal is fewer of its actions away. The oracle's geodesic map is the
ground truth they should resemble; ``rank_correlation(-Q, geodesic)`` sums that up in one number.

``python -m analysis.qmap`` draws them for a checkpoint (``analysis/qmap.py``).
"""

from __future__ import annotations

from pathlib import Path

import torch

from envs.grid_maze import is_free


def grid_points(walls: torch.Tensor, per_cell: int = 4) -> tuple[torch.Tensor, torch.Tensor, int, int]:
    """Pixel centres covering the maze, ``per_cell`` per cell and axis: ``points (R*C, 2)`` in
    (row, col) maze units, ``free (R, C)`` bool, and ``R, C``."""
    n_rows, n_cols = walls.shape
    R, C = n_rows * per_cell, n_cols * per_cell
    r = (torch.arange(R, dtype=torch.float32) + 0.5) / per_cell
    c = (torch.arange(C, dtype=torch.float32) + 0.5) / per_cell
    pts = torch.stack(torch.meshgrid(r, c, indexing="ij"), -1).reshape(-1, 2)
    return pts, is_free(walls.cpu(), pts).reshape(R, C), R, C


@torch.no_grad()
def q_maps(agent, goal: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """``(k, N)``: layer i's Q for reaching ``goal (dim G,)`` from each of ``points (N, dim G)``."""
    sp = agent.spaces
    dev = sp.goal.low.device
    s = sp.f_goal_to_state(points.to(dev))
    out = []
    for i in range(agent.k):
        g = agent.to_layer_goal(i, goal.to(dev)).expand(len(s), -1)
        out.append(agent.Q(i, s, g, agent.pi(i, s, g), reduce="mean").reshape(-1))
    return torch.stack(out).cpu()


def rank_correlation(x: torch.Tensor, y: torch.Tensor) -> float:
    """Spearman rank correlation over the entries where both are finite (ties get their mean rank)."""
    m = torch.isfinite(x) & torch.isfinite(y)
    x, y = x[m].double(), y[m].double()
    if len(x) < 2:
        return float("nan")

    def ranks(v):
        order = torch.argsort(v)
        r = torch.empty_like(v)
        r[order] = torch.arange(len(v), dtype=v.dtype)
        uniq, inv = torch.unique(v, return_inverse=True)  # average the ranks of ties
        sums = torch.zeros(len(uniq), dtype=v.dtype).index_add_(0, inv, r)
        counts = torch.zeros(len(uniq), dtype=v.dtype).index_add_(0, inv, torch.ones_like(r))
        return (sums / counts)[inv]

    rx, ry = ranks(x), ranks(y)
    rx, ry = rx - rx.mean(), ry - ry.mean()
    den = (rx.norm() * ry.norm()).item()
    return float((rx * ry).sum().item() / den) if den > 0 else float("nan")


class QMapProbe:
    """Fixed goal and grid, evaluated again and again (e.g. at each test run of a training).

    The grid covers the maze's cells; ``from_cells`` / ``to_cells`` map (row, col) cell coordinates
    to G and back (None: G is in cell units, as in the point maze); ``goal`` and ``geodesic`` are in G.
    ``goal_cells`` is the goal in cell coordinates, for drawing.
    """

    def __init__(self, walls: torch.Tensor, goal: torch.Tensor, geodesic, per_cell: int = 4, to_cells=None, from_cells=None):
        self.walls, self.goal = walls.cpu(), torch.as_tensor(goal, dtype=torch.float32)
        self.goal_cells = to_cells(self.goal) if to_cells is not None else self.goal
        if not bool(is_free(self.walls, self.goal_cells.reshape(1, 2)).all()):
            raise ValueError(f"Q-map goal {self.goal.tolist()} is not in free space: pick a goal inside the maze")
        cells, self.free, self.R, self.C = grid_points(self.walls, per_cell)
        self.points = from_cells(cells) if from_cells is not None else cells
        self.per_cell = per_cell
        geo = geodesic(self.points, self.goal.expand_as(self.points)).reshape(self.R, self.C)
        self.geodesic = torch.where(self.free, geo, torch.full_like(geo, float("nan")))

    def __call__(self, agent) -> tuple[torch.Tensor, list[float]]:
        """Per-layer maps ``(k, R, C)`` (NaN in walls) and each layer's rank correlation of -Q
        with the geodesic distance."""
        q = q_maps(agent, self.goal, self.points).reshape(-1, self.R, self.C)
        q = torch.where(self.free, q, torch.full_like(q, float("nan")))
        corr = [rank_correlation(-q[i].reshape(-1), self.geodesic.reshape(-1)) for i in range(q.shape[0])]
        return q, corr


def qmap_figure(q: torch.Tensor, geodesic: torch.Tensor, goal: torch.Tensor, H: int, per_cell: int,
                path: str | Path, corr: list[float] | None = None) -> Path:
    """One panel per layer (fixed range [-H, 0]) plus the geodesic map, goal (in cell coordinates) marked; saved as PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    k = q.shape[0]
    fig, axes = plt.subplots(1, k + 1, figsize=(3.2 * (k + 1), 3.2))
    gx, gy = goal[1] * per_cell - 0.5, goal[0] * per_cell - 0.5
    for i in range(k):
        im = axes[i].imshow(q[i].numpy(), vmin=-H, vmax=0, cmap="viridis")
        title = f"layer {i} Q" + (f" (rank corr {corr[i]:.2f})" if corr else "")
        axes[i].set_title(title, fontsize=9)
        fig.colorbar(im, ax=axes[i], fraction=0.046)
    im = axes[k].imshow(-geodesic.numpy(), cmap="viridis")
    axes[k].set_title("-geodesic distance (oracle)", fontsize=9)
    fig.colorbar(im, ax=axes[k], fraction=0.046)
    for ax in axes:
        ax.plot([gx], [gy], marker="*", color="red", markersize=12)
        ax.set_xticks([])
        ax.set_yticks([])
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def default_qmap_goal(env) -> torch.Tensor:
    """A fixed Q-map goal: the centre of the free cell farthest (geodesic) from the first free cell."""
    from envs.grid_maze import free_cells

    centres = env.from_cells(free_cells(env.walls.cpu()).float() + 0.5)
    d = env.geodesic(centres[:1].expand_as(centres), centres)
    return centres[int(torch.argmax(torch.where(torch.isfinite(d), d, -1.0)))]


def checkpoint_rank_correlations(path: str | Path, per_cell: int = 2) -> list[float]:
    """Each layer's rank correlation of -Q with the geodesic distance to ``default_qmap_goal``, for the
    checkpoint at ``path`` (on CPU, in the checkpoint's own env: point maze or ant)."""
    from hac.checkpoint import load_checkpoint
    from hac.factory import agent_from_checkpoint, build_checked

    agent, spec = agent_from_checkpoint(load_checkpoint(path), "cpu")
    env = build_checked(spec, 1, 0)
    probe = QMapProbe(env.walls, default_qmap_goal(env), env.geodesic, per_cell, env.to_cells, env.from_cells)
    return [round(c, 4) for c in probe(agent)[1]]
