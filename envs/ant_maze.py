"""A batched TorchRL env: N MuJoCo ants in a grid maze (HAC's ant four rooms, and the ant reacher).

The MuJoCo model is gymnasium-robotics' AntMaze model: Gymnasium's ant plus one box per wall
cell of ``maze`` (cells 4 m wide, walls 2 m high), built by ``gymnasium_robotics``'s
``Maze.make_maze``. We step one ``MjData`` per env of that one model with MuJoCo directly instead of
going through ``AntMazeEnv.step``: resets can then put an ant at an exact position (the test pairs,
the planners' queries) and reset only some envs, and no per-env wrapper work is done. What
AntMaze lacks for HAC is added here: a sparse reward in HAC's convention (-1 per step, 0 and
terminated once every goal coordinate is within ``goal_threshold``), a time limit, and an episode
end when the ant flips over (its torso's up axis points down), which AntMaze never detects.

Coordinates are AntMaze's ``(x, y)`` in metres, the maze centred on the origin: map cell
``(row, col)`` has its centre at ``x = (col + 0.5) * 4 - width / 2``, ``y = height / 2 - (row + 0.5) * 4``.
State S = ``qpos`` (15: torso x, y, z, quaternion w, x, y, z, 8 joint angles) then ``qvel`` (14).
"""

from __future__ import annotations

import os
from collections.abc import Sequence

import mujoco
import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Binary, Bounded, Composite, Unbounded
from torchrl.envs import EnvBase

from envs import keys
from envs.geodesic import GeodesicDistance
from envs.grid_maze import is_free, parse_maze, room_labels, room_of
from envs.names import PAIRS
from envs.spaces import AntSpaces, Box, reached

CELL = 4.0  # AntMaze's cell size (m); its constructor fixes it, our model takes any (``cell``)
WALL_HEIGHT = 0.5  # AntMaze's maze_height (in cells)

# HAC's ant four rooms: four 2x2-cell rooms, one 1-cell door between each pair of neighbours
# (with 3 m cells, as conf/env/ant.yaml: 6 m rooms, 3 m doors, 15 m inside the outer wall).
ANT_FOUR_ROOMS: tuple[str, ...] = (
    "1111111",
    "1001001",
    "1000001",
    "1101011",
    "1000001",
    "1001001",
    "1111111",
)
# The ant reacher: an open 16 m x 16 m arena.
ANT_OPEN: tuple[str, ...] = ("111111", "100001", "100001", "100001", "100001", "111111")
ANT_MAZES: dict[str, tuple[str, ...]] = {"four_rooms": ANT_FOUR_ROOMS, "open": ANT_OPEN}


def build_model(rows: Sequence[str], cell: float = CELL) -> mujoco.MjModel:
    """AntMaze's MuJoCo model (Gymnasium's ant.xml plus the maze's wall boxes) for ``rows``, ``cell`` m a cell."""
    import contextlib
    import io

    from gymnasium.envs.mujoco import ant_v5

    with contextlib.redirect_stderr(io.StringIO()):  # its import prints a notice about the Adroit hand envs
        from gymnasium_robotics.envs.maze.maze_v4 import Maze

    ant_xml = os.path.join(os.path.dirname(ant_v5.__file__), "assets", "ant.xml")
    maze_map = [[1 if c in "1#" else 0 for c in row] for row in rows]
    _, xml_path = Maze.make_maze(ant_xml, maze_map, cell, WALL_HEIGHT)
    try:
        return mujoco.MjModel.from_xml_path(xml_path)
    finally:
        os.remove(xml_path)


def flipped(qpos: torch.Tensor, min_up: float = 0.0, max_height: float | None = None) -> torch.Tensor:
    """``(..., 15) -> (...)``: the ant has failed: its torso's up axis has a vertical component below
    ``min_up`` (0: it points below the horizon; 0.5: tilted over 60 degrees; quaternion w, x, y, z),
    or, with ``max_height``, the torso is higher than that (m: a jump, as Gymnasium's ``healthy_z_range``)."""
    qx, qy = qpos[..., 4], qpos[..., 5]
    out = 1 - 2 * (qx**2 + qy**2) < min_up
    return out if max_height is None else out | (qpos[..., 2] > max_height)


class MetricGeodesic:
    """A cell-unit ``GeodesicDistance`` read in metres: ``(N, 2), (N, 2)`` (x, y) -> ``(N,)``."""

    def __init__(self, geodesic: GeodesicDistance, to_cells, cell: float):
        self.cells, self.to_cells, self.cell = geodesic, to_cells, cell

    def __call__(self, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        return self.cells(self.to_cells(a.cpu().float()), self.to_cells(b.cpu().float())) * self.cell


class AntMazeEnv(EnvBase):
    """``num_envs`` ants in ``maze``; see the module docstring.

    ``pairs``: how starts and goals are drawn at a reset: ``rooms`` (HAC's four rooms: the goal in a
    random room, the ant starting in another), ``uniform`` (both anywhere in free space) or ``mixed``
    (each pair drawn one way or the other with equal odds). ``switch_pairs_at``: once this env has
    taken that many env steps (each of its envs' steps counted; ``env_steps``), resets draw
    ``switch_pairs_to`` pairs instead: a curriculum (e.g. uniform pairs first, then room pairs).
    ``start_margin`` / ``goal_margin``: how close (m) to a cell's edge a start / goal may be drawn
    (an ant's legs reach about 1 m from its torso). ``frame_skip``: MuJoCo steps of ``timestep`` seconds
    per action; the defaults (RK4, 0.02 s x 15 = 0.3 s) are HAC's ant's, twice as fast to simulate as
    Gymnasium's 0.01 s steps. A flip also sets ``failed``: the trainer turns it into a terminal -H
    transition for every layer (nothing else in HAC's rewards tells the agent a flip is bad).
    ``gear``: the motors' gear (torque per unit of control). Gymnasium's ant has 150, which flips
    every ant within 15 s of uniform random actions (and so does exploration); HAC's own ant has 16,
    the default: trained gaits at 30 still flipped.
    ``cell``: the side of a map cell (m); AntMaze fixes 4, HAC's four rooms is about 3 (16.5 m across).
    ``fail_up`` / ``fail_height``: the episode also ends as a failure once the torso's up axis has a
    vertical component below ``fail_up`` (default 0: flipped over) or the torso rises above
    ``fail_height`` m (default none), so a gait that tilts or hops is cut short and penalised.
    ``subgoal_height`` / ``subgoal_speed``: the subgoal box's torso height range (m) and velocity
    bound (m/s); the defaults (0-1 m, 3 m/s) are HAC's. Subgoals the layer below can only meet by
    jumping or running flip ants.
    """

    def __init__(
        self,
        maze: Sequence[str] | str = "four_rooms",
        num_envs: int = 1,
        max_steps: int = 500,
        goal_threshold: float = 0.5,
        subgoal_threshold: Sequence[float] = (0.4, 0.4, 0.2, 0.8, 0.8),
        frame_skip: int = 15,
        timestep: float = 0.02,
        pairs: str = "rooms",
        switch_pairs_at: int | None = None,
        switch_pairs_to: str = "rooms",
        start_margin: float = 1.0,
        goal_margin: float = 0.5,
        max_speed: float = 1.0,
        subgoal_height: Sequence[float] = (0.0, 1.0),
        subgoal_speed: float = 3.0,
        gear: float = 16.0,
        cell: float = CELL,
        fail_up: float = 0.0,
        fail_height: float | None = None,
        seed: int | None = None,
        device: str | torch.device = "cpu",
    ):
        if isinstance(maze, str):
            if maze not in ANT_MAZES:
                raise ValueError(f"unknown ant maze {maze!r}: pick one of {sorted(ANT_MAZES)} or give the map as a list of rows")
            maze = ANT_MAZES[maze]
        for name, v, lo in (("num_envs", num_envs, 1), ("max_steps", max_steps, 1), ("frame_skip", frame_skip, 1)):
            if not isinstance(v, int) or v < lo:
                raise ValueError(f"{name} must be an integer >= {lo}, got {v!r}")
        if goal_threshold <= 0:
            raise ValueError(f"goal_threshold must be > 0, got {goal_threshold}")
        if len(subgoal_threshold) != 5 or min(subgoal_threshold) <= 0:
            raise ValueError(f"subgoal_threshold must be 5 positive values (x, y, z, vx, vy), got {list(subgoal_threshold)}")
        if pairs not in PAIRS:
            raise ValueError(f"pairs must be one of {PAIRS}, got {pairs!r}")
        if switch_pairs_to not in PAIRS:
            raise ValueError(f"switch_pairs_to must be one of {PAIRS}, got {switch_pairs_to!r}")
        if switch_pairs_at is not None and (isinstance(switch_pairs_at, bool) or not isinstance(switch_pairs_at, int)
                                            or switch_pairs_at < 0):
            raise ValueError(f"switch_pairs_at must be null or an integer >= 0 (env steps), got {switch_pairs_at!r}")
        if not cell > 0:
            raise ValueError(f"cell must be > 0 m, got {cell}")
        self.cell = float(cell)
        if not 0 <= start_margin < self.cell / 2 or not 0 <= goal_margin < self.cell / 2:
            raise ValueError(f"start_margin and goal_margin must be in [0, {self.cell / 2}) m, got {start_margin}, {goal_margin}")
        if not 0 < timestep <= 0.05:
            raise ValueError(f"timestep must be in (0, 0.05] s (RK4 on an ant is unstable above), got {timestep}")
        if len(subgoal_height) != 2 or not 0 <= subgoal_height[0] < subgoal_height[1]:
            raise ValueError(f"subgoal_height must be [low, high] with 0 <= low < high (m), got {list(subgoal_height)}")
        if subgoal_speed <= 0:
            raise ValueError(f"subgoal_speed must be > 0 (m/s), got {subgoal_speed}")
        if gear <= 0:
            raise ValueError(f"gear must be > 0, got {gear}")
        if not -1 <= fail_up < 1:
            raise ValueError(f"fail_up must be in [-1, 1) (the up axis' vertical component; 0: flipped), got {fail_up}")
        if fail_height is not None and fail_height <= 0.6:
            raise ValueError(f"fail_height must be null or above the standing torso height (~0.6 m), got {fail_height}")
        self.fail_up, self.fail_height = float(fail_up), None if fail_height is None else float(fail_height)
        super().__init__(device=device, batch_size=torch.Size([num_envs]))
        self.rows = list(maze)
        self.walls = parse_maze(self.rows)  # (n_rows, n_cols) bool, on the CPU
        self.rooms = room_labels(self.rows)
        self._geodesic: MetricGeodesic | None = None
        for name, p in (("pairs", pairs), ("switch_pairs_to", None if switch_pairs_at is None else switch_pairs_to)):
            if p in ("rooms", "mixed") and int(self.rooms.max()) < 1:
                raise ValueError(f"{name}={p!r} needs a maze with at least two rooms; use {name}='uniform'")
        # not "self.frame_skip": TorchRL wraps an env with that attribute in a step-repeating transform
        self.max_steps, self.mujoco_steps, self.pairs = max_steps, frame_skip, pairs
        self.switch_pairs_at, self.switch_pairs_to = switch_pairs_at, switch_pairs_to
        self.env_steps = 0  # env steps taken (all envs'); a resumed run's trainer sets where it starts
        self.start_margin, self.goal_margin = start_margin, goal_margin
        self.model = build_model(self.rows, self.cell)
        self.model.actuator_gear[:, 0] = gear
        self.model.opt.timestep = timestep
        self._data = [mujoco.MjData(self.model) for _ in range(num_envs)]
        self.standing_qpos = self._settle()
        n_rows, n_cols = self.walls.shape
        self.half_extent = torch.tensor([n_cols * self.cell / 2, n_rows * self.cell / 2])
        self.subgoal_height, self.subgoal_speed = (float(subgoal_height[0]), float(subgoal_height[1])), float(subgoal_speed)
        self.spaces = self._make_spaces(goal_threshold, subgoal_threshold, max_speed)
        self.rng = torch.Generator()
        self._set_seed(seed)
        self._make_specs()
        self._qpos = np.zeros((num_envs, self.model.nq))
        self._qvel = np.zeros((num_envs, self.model.nv))
        self._goal = torch.zeros(num_envs, 2)
        self._steps = torch.zeros(num_envs, dtype=torch.long)
        self._queued: tuple[torch.Tensor | None, torch.Tensor | None] = (None, None)

    # -- geometry ----------------------------------------------------------------------------
    def cell_to_xy(self, cell: torch.Tensor) -> torch.Tensor:
        """``(..., 2)`` (row, col) cell coordinates (floats; a cell's centre is +0.5) -> ``(..., 2)`` (x, y) m."""
        n_rows, n_cols = self.walls.shape
        return torch.stack([cell[..., 1] * self.cell - n_cols * self.cell / 2, n_rows * self.cell / 2 - cell[..., 0] * self.cell], -1)

    def xy_to_cell(self, xy: torch.Tensor) -> torch.Tensor:
        """``(..., 2)`` (x, y) m -> ``(..., 2)`` (row, col) cell coordinates, the inverse of ``cell_to_xy``."""
        n_rows, n_cols = self.walls.shape
        return torch.stack([(n_rows * self.cell / 2 - xy[..., 1]) / self.cell, (xy[..., 0] + n_cols * self.cell / 2) / self.cell], -1)

    to_cells = xy_to_cell  # the names the Q-maps and recordings use (G -> cells, cells -> G)
    from_cells = cell_to_xy

    @property
    def geodesic(self) -> MetricGeodesic:
        """Shortest-path distance (m) between positions (x, y) around the wall cells (built on first use)."""
        if self._geodesic is None:
            self._geodesic = MetricGeodesic(GeodesicDistance(self.walls), self.xy_to_cell, self.cell)
        return self._geodesic

    def wall_boxes(self) -> tuple[np.ndarray, np.ndarray]:
        """The wall boxes of the MuJoCo model: centres ``(n, 3)`` and half sizes ``(n, 3)`` in metres."""
        ids = [i for i in range(self.model.ngeom) if self.model.geom(i).name.startswith("block_")]
        return self.model.geom_pos[ids].copy(), self.model.geom_size[ids].copy()

    def is_free(self, xy: torch.Tensor) -> torch.Tensor:
        """``(..., 2) -> (...)``: the position lies in a free cell."""
        return is_free(self.walls, self.xy_to_cell(xy.cpu().float()))

    def room_of(self, xy: torch.Tensor) -> torch.Tensor:
        """``(..., 2) -> (...)``: the room of each position (x, y) (-1 in walls and doors)."""
        return room_of(self.rooms, self.xy_to_cell(xy.cpu().float()))

    def sample_start(self, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """``(n, 2)`` starts uniform over the free cells, ``start_margin`` from a cell edge (room for the legs)."""
        return self.sample_free(n, generator, self.start_margin)

    def _sample_in_cells(self, cells: torch.Tensor, margin: float, generator: torch.Generator) -> torch.Tensor:
        u = torch.rand(cells.shape[0], 2, generator=generator)
        inside = margin / self.cell + u * (1 - 2 * margin / self.cell)
        return self.cell_to_xy(cells.float() + inside)

    def _cells(self, room: int | None = None) -> torch.Tensor:
        free = ~self.walls if room is None else self.rooms == room
        return torch.nonzero(free)

    def sample_free(self, n: int, generator: torch.Generator | None = None, margin: float | None = None) -> torch.Tensor:
        """``(n, 2)`` positions uniform over the free cells, at least ``margin`` (default the goal margin) from a cell edge."""
        g = generator or self.rng
        cells = self._cells()
        pick = cells[torch.randint(len(cells), (n,), generator=g)]
        return self._sample_in_cells(pick, self.goal_margin if margin is None else margin, g)

    def sample_pairs(self, n: int, generator: torch.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """``n`` (start, goal) pairs, ``(n, 2), (n, 2)``, drawn as ``current_pairs`` says."""
        g, pairs = generator or self.rng, self.current_pairs
        if pairs == "uniform":
            return self._uniform_pairs(n, g)
        if pairs == "mixed":
            (s_r, g_r), (s_u, g_u) = self._room_pairs(n, g), self._uniform_pairs(n, g)
            room = (torch.rand(n, generator=g) < 0.5).unsqueeze(-1)
            return torch.where(room, s_r, s_u), torch.where(room, g_r, g_u)
        return self._room_pairs(n, g)

    @property
    def current_pairs(self) -> str:
        """How resets draw pairs now: ``pairs``, or ``switch_pairs_to`` from ``switch_pairs_at`` env steps on."""
        switched = self.switch_pairs_at is not None and self.env_steps >= self.switch_pairs_at
        return self.switch_pairs_to if switched else self.pairs

    def _uniform_pairs(self, n: int, g: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
        return self.sample_free(n, g, self.start_margin), self.sample_free(n, g, self.goal_margin)

    def _room_pairs(self, n: int, g: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
        n_rooms = int(self.rooms.max()) + 1
        goal_room = torch.randint(n_rooms, (n,), generator=g)
        start_room = (goal_room + torch.randint(1, n_rooms, (n,), generator=g)) % n_rooms  # any other room
        starts, goals = torch.empty(n, 2), torch.empty(n, 2)
        for r in range(n_rooms):
            cells = self._cells(r)
            for room, margin, out in ((start_room, self.start_margin, starts), (goal_room, self.goal_margin, goals)):
                idx = torch.nonzero(room == r).flatten()
                if len(idx):
                    pick = cells[torch.randint(len(cells), (len(idx),), generator=g)]
                    out[idx] = self._sample_in_cells(pick, margin, g)
        return starts, goals

    # -- physics -----------------------------------------------------------------------------
    def _settle(self) -> np.ndarray:
        """The ant's resting pose: dropped from the model's initial pose in a free cell, zero controls."""
        d = mujoco.MjData(self.model)
        cell = torch.nonzero(~self.walls)[0].float() + 0.5
        d.qpos[:2] = self.cell_to_xy(cell).numpy()
        mujoco.mj_forward(self.model, d)
        mujoco.mj_step(self.model, d, nstep=200)
        q = d.qpos.copy()
        q[:2] = 0.0
        q[3:7] = (1.0, 0.0, 0.0, 0.0)
        return q

    def _make_spaces(self, goal_threshold: float, subgoal_threshold: Sequence[float], max_speed: float) -> AntSpaces:
        inner = self.half_extent - self.cell  # the free area lies inside the outer wall
        lin, ang, joint = 4.0, 10.0, 20.0  # velocity scales (normalisation only)
        qpos_hi = torch.tensor([*inner.tolist(), 1.0, 1, 1, 1, 1, *[1.5] * 8])
        qpos_lo = torch.tensor([*(-inner).tolist(), 0.0, -1, -1, -1, -1, *[-1.5] * 8])
        qvel_hi = torch.tensor([lin] * 3 + [ang] * 3 + [joint] * 8)
        state = Box(torch.cat([qpos_lo, -qvel_hi]), torch.cat([qpos_hi, qvel_hi]))
        goal = Box(-inner, inner.clone())
        (z_lo, z_hi), v_max = self.subgoal_height, self.subgoal_speed
        subgoal = Box(torch.tensor([*(-inner).tolist(), z_lo, -v_max, -v_max]), torch.tensor([*inner.tolist(), z_hi, v_max, v_max]))
        action = Box(-torch.ones(self.model.nu), torch.ones(self.model.nu))
        dev = self.device
        return AntSpaces(state.to(dev), goal.to(dev), subgoal.to(dev), action.to(dev),
                         torch.full((2,), float(goal_threshold), device=dev),
                         torch.tensor([float(x) for x in subgoal_threshold], device=dev),
                         torch.tensor(self.standing_qpos, dtype=torch.float32, device=dev),
                         max_speed * self.mujoco_steps * float(self.model.opt.timestep))

    def _make_specs(self) -> None:
        b, dev = self.batch_size, self.device
        dim_s = self.model.nq + self.model.nv
        self.observation_spec = Composite(
            {keys.OBS: Unbounded(shape=(*b, dim_s), device=dev), keys.ACHIEVED_GOAL: Unbounded(shape=(*b, 2), device=dev),
             keys.DESIRED_GOAL: Unbounded(shape=(*b, 2), device=dev)}, shape=b)
        self.action_spec = Bounded(low=-1.0, high=1.0, shape=(*b, self.model.nu), device=dev)
        self.reward_spec = Unbounded(shape=(*b, 1), device=dev)
        flag = Binary(n=1, shape=(*b, 1), dtype=torch.bool, device=dev)
        self.done_spec = Composite({keys.DONE: flag.clone(), keys.TERMINATED: flag.clone(), keys.TRUNCATED: flag.clone()}, shape=b)
        self.observation_spec[keys.FAILED] = flag.clone()

    def queue_reset(self, start: torch.Tensor | None = None, goal: torch.Tensor | None = None) -> None:
        """Use these ``(num_envs, 2)`` start / goal positions (x, y) at the next reset; the ant starts
        standing at rest. Goes through any TorchRL transform stack."""
        for name, x in (("start", start), ("goal", goal)):
            if x is None:
                continue
            if tuple(x.shape) != (*self.batch_size, 2):
                raise ValueError(f"queue_reset {name} must have shape {(*self.batch_size, 2)}, got {tuple(x.shape)}")
            if not bool(self.is_free(x).all()):
                raise ValueError(f"queue_reset {name} holds a position inside a wall or outside the maze")
        self._queued = (None if start is None else start.cpu().float(), None if goal is None else goal.cpu().float())

    def _state(self) -> torch.Tensor:
        return torch.from_numpy(np.concatenate([self._qpos, self._qvel], 1)).float()

    def _obs(self, failed: torch.Tensor | None = None) -> TensorDict:
        s = self._state()
        failed = torch.zeros(*self.batch_size, dtype=torch.bool) if failed is None else failed
        return TensorDict({keys.OBS: s, keys.ACHIEVED_GOAL: s[:, :2].clone(), keys.DESIRED_GOAL: self._goal.clone(),
                           keys.FAILED: failed.unsqueeze(-1)}, batch_size=self.batch_size).to(self.device)

    def _reset(self, tensordict: TensorDictBase | None) -> TensorDictBase:
        n_envs = self.batch_size.numel()
        mask = torch.ones(n_envs, dtype=torch.bool)
        if tensordict is not None and "_reset" in tensordict.keys():
            mask = tensordict.get("_reset").reshape(n_envs).cpu()
        start, goal = self._queued
        self._queued = (None, None)
        idx = torch.nonzero(mask).flatten()
        s_new, g_new = self.sample_pairs(len(idx))
        s_new = s_new if start is None else start[idx]
        g_new = g_new if goal is None else goal[idx]
        for j, i in enumerate(idx.tolist()):
            d = self._data[i]
            mujoco.mj_resetData(self.model, d)
            d.qpos[:] = self.standing_qpos
            d.qpos[:2] = s_new[j].numpy()
            mujoco.mj_forward(self.model, d)
            self._qpos[i], self._qvel[i] = d.qpos, d.qvel
        self._goal[idx] = g_new
        self._steps[idx] = 0
        out = self._obs()
        false = torch.zeros(*self.batch_size, 1, dtype=torch.bool, device=self.device)
        out.update({keys.DONE: false, keys.TERMINATED: false.clone(), keys.TRUNCATED: false.clone()})
        return out

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get(keys.ACTION).clamp(-1.0, 1.0).cpu().double().numpy()
        for i, d in enumerate(self._data):
            d.ctrl[:] = action[i]
            mujoco.mj_step(self.model, d, nstep=self.mujoco_steps)
            self._qpos[i], self._qvel[i] = d.qpos, d.qvel
        self._steps += 1
        self.env_steps += len(self._data)
        s = self._state()
        success = reached(s[:, :2], self._goal, self.spaces.goal_threshold.cpu())
        fell = flipped(s[:, : self.model.nq], self.fail_up, self.fail_height) & ~success
        truncated = ((self._steps >= self.max_steps) & ~success) | fell
        out = self._obs(fell)
        out.update({
            keys.REWARD: (success.float() - 1.0).unsqueeze(-1),
            keys.TERMINATED: success.unsqueeze(-1),
            keys.TRUNCATED: truncated.unsqueeze(-1),
            keys.DONE: (success | truncated).unsqueeze(-1),
        })
        return out.to(self.device)

    def _set_seed(self, seed: int | None) -> None:
        if seed is None:
            seed = int(torch.empty((), dtype=torch.int64).random_().item())
        self.rng.manual_seed(int(seed))
