"""How an executed episode ended: reached, flipped, stuck or timed out (pure functions on tensors).

- ``reached``: the env's goal test held within the episode's limit.
- ``flipped``: the env flagged a failure nothing can undo (``keys.FAILED``: an ant on its back), which
  ends the episode as a failure.
- ``stuck``: out of time, and for the last ``window`` actions the agent stayed within ``radius`` (in
  G's units) of one point: no progress, e.g. an ant pressed against a wall beside a door.
- ``timed_out``: out of time while still moving.

``StillClock`` measures "stayed within ``radius`` of one point" step by step (the executor uses it
online to re-plan a stuck episode); ``classify`` turns a finished episode batch into outcomes.
"""

from __future__ import annotations

import torch

OUTCOMES = ("reached", "flipped", "stuck", "timed_out")


class StillClock:
    """Per episode, how many actions the position has stayed within ``radius`` of an anchor.

    The anchor is where the episode was when the clock last restarted; moving farther than
    ``radius`` from it restarts the clock there. ``positions (N, d)`` at each ``update``.
    """

    def __init__(self, positions: torch.Tensor, radius: float):
        if radius <= 0:
            raise ValueError(f"stuck radius must be > 0 (in G's units), got {radius}")
        self.radius = float(radius)
        self.anchor = positions.clone()
        self.age = torch.zeros(positions.shape[0], dtype=torch.long, device=positions.device)

    def update(self, positions: torch.Tensor) -> torch.Tensor:
        """One action later: ``(N,)`` actions spent within ``radius`` of the anchor."""
        moved = (positions - self.anchor).norm(dim=-1) > self.radius
        self.anchor = torch.where(moved.unsqueeze(-1), positions, self.anchor)
        self.age = torch.where(moved, torch.zeros_like(self.age), self.age + 1)
        return self.age

    def restart(self, mask: torch.Tensor, positions: torch.Tensor) -> None:
        """Restart the clock of the masked episodes where they stand (e.g. after a re-plan)."""
        self.anchor = torch.where(mask.unsqueeze(-1), positions, self.anchor)
        self.age = torch.where(mask, torch.zeros_like(self.age), self.age)


def still_at_end(trajectory: torch.Tensor, steps: torch.Tensor, radius: float) -> torch.Tensor:
    """``trajectory (T + 1, N, d)`` positions, ``steps (N,)`` actions each episode ran: ``(N,)`` how
    many of its last actions each episode spent within ``radius`` of one point (``StillClock``)."""
    clock = StillClock(trajectory[0], radius)
    age = torch.zeros(trajectory.shape[1], dtype=torch.long)
    for t in range(1, trajectory.shape[0]):
        a = clock.update(trajectory[t]).cpu()
        age = torch.where(steps.cpu() >= t, a, age)
    return age


def classify(success: torch.Tensor, failed: torch.Tensor, trajectory: torch.Tensor, steps: torch.Tensor,
             window: int, radius: float) -> list[str]:
    """One outcome of ``OUTCOMES`` per episode. ``success``, ``failed (N,)`` bool; ``trajectory
    (T + 1, N, d)`` positions in G; ``steps (N,)`` actions run; a time-out is ``stuck`` when its
    last ``window`` actions stayed within ``radius`` of one point."""
    if window < 1:
        raise ValueError(f"stuck window must be >= 1 action, got {window}")
    still = still_at_end(trajectory, steps, radius)
    out = []
    for b in range(len(success)):
        if bool(success[b]):
            out.append("reached")
        elif bool(failed[b]):
            out.append("flipped")
        elif int(still[b]) >= window:
            out.append("stuck")
        else:
            out.append("timed_out")
    return out
