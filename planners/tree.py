"""A search tree in goal space with preallocated, growing tensor storage."""

from __future__ import annotations

import torch


class Tree:
    """Nodes ``(M, dim G)``, their states ``f_{G->S}(node)`` ``(M, dim S)``, parent index (-1 at the
    root) and the cost of the edge from the parent."""

    def __init__(self, dim_goal: int, dim_state: int, device, capacity: int = 256):
        self.device = device
        self._nodes = torch.zeros(capacity, dim_goal, device=device)
        self._states = torch.zeros(capacity, dim_state, device=device)
        self._parent = torch.full((capacity,), -1, dtype=torch.long, device=device)
        self._edge = torch.zeros(capacity, device=device)
        self.size = 0

    def __len__(self) -> int:
        return self.size

    def _grow(self) -> None:
        cap = self._nodes.shape[0] * 2
        for name in ("_nodes", "_states", "_parent", "_edge"):
            old = getattr(self, name)
            new = torch.full((cap, *old.shape[1:]), -1 if name == "_parent" else 0, dtype=old.dtype, device=self.device)
            new[: self.size] = old[: self.size]
            setattr(self, name, new)

    def add(self, node: torch.Tensor, state: torch.Tensor, parent: int, edge_cost: float) -> int:
        if self.size == self._nodes.shape[0]:
            self._grow()
        j = self.size
        self._nodes[j], self._states[j] = node, state
        self._parent[j], self._edge[j] = parent, edge_cost
        self.size += 1
        return j

    @property
    def nodes(self) -> torch.Tensor:
        return self._nodes[: self.size]

    @property
    def states(self) -> torch.Tensor:
        return self._states[: self.size]

    @property
    def parent(self) -> torch.Tensor:
        return self._parent[: self.size]

    @property
    def edge_cost(self) -> torch.Tensor:
        return self._edge[: self.size]

    def set_parent(self, j: int, parent: int, edge_cost: float) -> None:
        self._parent[j], self._edge[j] = parent, edge_cost

    def costs(self) -> torch.Tensor:
        """Cost from the root to every node ``(M,)``, by pointer doubling (log depth passes)."""
        acc = self.edge_cost.clone()
        acc[self.parent < 0] = 0.0
        p = self.parent.clone()
        while bool((p >= 0).any()):
            has = p >= 0
            safe = p.clamp(min=0)
            acc = torch.where(has, acc + acc[safe], acc)
            p = torch.where(has, p[safe], p)
        return acc

    def path_to(self, j: int) -> list[int]:
        """Node indices from the root to ``j``."""
        out, parent = [], self.parent.tolist()
        while j >= 0:
            out.append(j)
            j = parent[j]
            if len(out) > self.size:
                raise RuntimeError("tree has a cycle")
        return out[::-1]

    def edges(self) -> torch.Tensor:
        child = torch.nonzero(self.parent >= 0).reshape(-1)
        return torch.stack([self.parent[child], child], -1)
