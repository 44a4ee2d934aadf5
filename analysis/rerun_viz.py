"""Rerun recordings (``.rrd``): Q-maps, planner trees and roadmaps, plans, walked paths, curves.

One recording per run, saved while it is written, with a default blueprint so the viewer opens
on a ready layout: the maze (walls, top layer's Q-map, goal, trees, plans, paths), one tab per
layer's Q-map, the oracle's geodesic map, and the curves. Drawing coordinates: one unit is one
Q-map pixel, ``x = col * per_cell``, ``y = row * per_cell`` in maze-cell units; positions in G are
mapped to cells by ``to_cells`` first (the identity for the point maze, metres -> cells for the ant:
its top-down view).

Entity paths: ``maze/walls`` (static), ``maze/geodesic`` (static), ``maze/qmap/layer_{i}``,
``maze/goal``, ``metrics/<name>``, and per evaluated episode ``episodes/{e}/tree/edges``,
``.../tree/nodes``, ``.../rejected``, ``.../roadmap/edges``, ``.../plan``, ``.../path``,
``.../start``, ``.../goal`` (and ``.../torso3d`` with 3D walls); per recorded test episode of a training ``tests/{e}/path``, ``.../goal``
and, where the env has 3D walls (the ant), ``world/walls`` (static) and ``tests/{e}/torso3d``.
Timelines: ``env_steps`` (training), ``plan_step`` (one tick per new
tree edge or episode event, across an evaluation).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb
import torch

from envs.grid_maze import wall_rectangles

WALL, TREE, REJECTED, PLAN = (90, 90, 90), (120, 170, 255), (255, 120, 60), (255, 230, 0)
OK, FAIL, GOAL = (40, 220, 90), (230, 40, 40), (255, 40, 200)


def make_blueprint(k: int, three_d: bool = False, curves: bool = True) -> rrb.Blueprint:
    grow = rrb.VisibleTimeRange("plan_step", start=rrb.TimeRangeBoundary.infinite(), end=rrb.TimeRangeBoundary.cursor_relative())
    maze = rrb.Spatial2DView(name="maze", origin="/", time_ranges=[grow],
                             contents=["maze/walls", f"maze/qmap/layer_{k - 1}", "maze/goal", "episodes/**",
                                       "tests/*/path", "tests/*/goal"])
    layers = [rrb.Spatial2DView(name=f"Q layer {i}", origin="/", contents=[f"maze/qmap/layer_{i}", "maze/walls", "maze/goal"])
              for i in range(k)]
    geo = rrb.Spatial2DView(name="geodesic (oracle)", origin="/", contents=["maze/geodesic", "maze/walls", "maze/goal"])
    torso = ["world/**", "tests/*/torso3d", "episodes/*/torso3d"]
    extra = [rrb.Spatial3DView(name="torso 3D", origin="/", contents=torso)] if three_d else []
    tabs = rrb.Tabs(maze, *layers, geo, *extra)
    if not curves:  # an evaluation: no training curves to show
        return rrb.Blueprint(tabs, collapse_panels=False)
    return rrb.Blueprint(rrb.Horizontal(tabs, rrb.TimeSeriesView(name="curves", origin="metrics"), column_shares=[3, 2]),
                         collapse_panels=False)


class RerunRecorder:
    """Writes one ``.rrd`` (see the module docstring). ``recording_id``: the MLflow run id, if any."""

    def __init__(self, path: str | Path, walls: torch.Tensor, k: int, H: int, per_cell: int = 4,
                 recording_id: str | None = None, app_id: str = "hac_rrt", to_cells=None, walls_3d=None, curves: bool = True):
        """``to_cells``: G -> maze cells (None: G is in cells); ``walls_3d``: ``(centres (n, 3), half
        sizes (n, 3))`` of the wall boxes in the env's own frame, for a 3D view of torso paths;
        ``curves``: the layout has a curves panel (training recordings)."""
        self.path, self.k, self.H, self.pc = Path(path), k, H, per_cell
        self.to_cells = to_cells
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.rec = rr.RecordingStream(app_id, recording_id=recording_id)
        self.rec.save(str(self.path), default_blueprint=make_blueprint(k, walls_3d is not None, curves))
        if walls_3d is not None:
            centres, half = (np.asarray(x, dtype=np.float32) for x in walls_3d)
            self.rec.log("world/walls", rr.Boxes3D(centers=centres, half_sizes=half, colors=WALL), static=True)
        rects = wall_rectangles(walls.cpu()).numpy()
        mins = np.stack([rects[:, 1], rects[:, 0]], -1) * per_cell
        sizes = np.stack([rects[:, 3] - rects[:, 1], rects[:, 2] - rects[:, 0]], -1) * per_cell
        self.rec.log("maze/walls", rr.Boxes2D(mins=mins, sizes=sizes, colors=WALL, radii=0.08 * per_cell, draw_order=20.0), static=True)
        self._plan_step = 0
        self._views = {"torso3d"} if walls_3d is not None else set()

    def xy(self, pts: torch.Tensor) -> np.ndarray:
        """Positions in G ``(..., 2)`` -> drawing coordinates (x, y)."""
        pts = pts.detach().cpu().float()
        p = (self.to_cells(pts) if self.to_cells is not None else pts).numpy()
        return (p[..., ::-1] * self.pc).astype(np.float32)

    # training ----------------------------------------------------------------------------------
    def log_geodesic(self, geodesic: torch.Tensor) -> None:
        self.rec.log("maze/geodesic", rr.DepthImage(-geodesic.numpy().astype(np.float32), colormap="viridis",
                                                    depth_range=(float(-np.nanmax(geodesic.numpy())), 0.0)), static=True)

    def log_qmaps(self, step: int | None, q: torch.Tensor, goal: torch.Tensor, corr: list[float] | None = None) -> None:
        """``q (k, R, C)``: each layer's map, fixed range [-H, 0] so colours compare across time and layers.
        ``step`` None: static (an evaluation's one set of maps, shown on every timeline)."""
        static = step is None
        if not static:
            self.rec.set_time("env_steps", sequence=int(step))
        for i in range(q.shape[0]):
            self.rec.log(f"maze/qmap/layer_{i}", rr.DepthImage(q[i].numpy().astype(np.float32), colormap="viridis",
                                                               depth_range=(-float(self.H), 0.0), draw_order=0.0), static=static)
        self.rec.log("maze/goal", rr.Points2D(self.xy(goal.reshape(1, -1)[:, :2]), colors=GOAL, radii=0.4 * self.pc, draw_order=40.0),
                     static=static)
        if corr is not None and not static:
            self.log_scalars(step, {f"qmap_rank_corr/layer_{i}": c for i, c in enumerate(corr)})

    def log_scalars(self, step: int, values: dict[str, float]) -> None:
        self.rec.set_time("env_steps", sequence=int(step))
        for name, v in values.items():
            self.rec.log(f"metrics/{name}", rr.Scalars(float(v)))

    def log_test_episode(self, step: int, episode: int, path_g: torch.Tensor, states: torch.Tensor, success: bool,
                         goal: torch.Tensor) -> None:
        """A test episode of a training run: its path in G ``(T, 2)`` over the maze (green / red),
        its goal and, with 3D walls, the torso's path ``states[:, :3]`` in 3D."""
        self.rec.set_time("env_steps", sequence=int(step))
        e, color = f"tests/{episode}", OK if success else FAIL
        self.rec.log(f"{e}/path", rr.LineStrips2D([self.xy(path_g[:, :2])], colors=color, radii=0.06 * self.pc, draw_order=36.0))
        self.rec.log(f"{e}/goal", rr.Points2D(self.xy(goal.reshape(1, -1)[:, :2]), colors=GOAL, radii=0.25 * self.pc, draw_order=37.0))
        if "torso3d" in self._views:
            self.rec.log(f"{e}/torso3d", rr.LineStrips3D([states[:, :3].cpu().numpy().astype(np.float32)], colors=color, radii=0.05))

    # planning ----------------------------------------------------------------------------------
    def _tick(self) -> None:
        self._plan_step += 1
        self.rec.set_time("plan_step", sequence=self._plan_step)

    def log_plan(self, episode: int, start: torch.Tensor, goal: torch.Tensor, data, waypoints: torch.Tensor, tree: bool) -> None:
        """One solve: the tree growing (one new edge per ``plan_step``) or the roadmap, the rejected
        samples, then the plan from the start through the waypoints."""
        e = f"episodes/{episode}"
        self._tick()
        self.rec.log(f"{e}/start", rr.Points2D(self.xy(start[None, :2]), colors=OK, radii=0.3 * self.pc))
        self.rec.log(f"{e}/goal", rr.Points2D(self.xy(goal[None, :2]), colors=GOAL, radii=0.3 * self.pc))
        nodes = self.xy(data.nodes[:, :2]) if len(data.nodes) else np.zeros((0, 2), np.float32)
        edges = data.edges.cpu().numpy()
        if tree:
            for a, b in edges[np.argsort(edges[:, 1])] if len(edges) else []:  # in insertion order of the child
                self._tick()
                self.rec.log(f"{e}/tree/edges", rr.LineStrips2D([nodes[[a, b]]], colors=TREE, radii=0.05 * self.pc, draw_order=30.0))
            self.rec.log(f"{e}/tree/nodes", rr.Points2D(nodes, colors=TREE, radii=0.08 * self.pc, draw_order=31.0))
        elif len(edges):
            self.rec.log(f"{e}/roadmap/edges", rr.LineStrips2D(nodes[edges], colors=(*TREE, 60), radii=0.02 * self.pc, draw_order=29.0))
            self.rec.log(f"{e}/roadmap/nodes", rr.Points2D(nodes, colors=TREE, radii=0.06 * self.pc, draw_order=31.0))
        if data.rejected is not None and len(data.rejected):
            self.rec.log(f"{e}/rejected", rr.Points2D(self.xy(data.rejected[:, :2]), colors=REJECTED, radii=0.06 * self.pc,
                                                      draw_order=32.0))
        self._tick()
        line = torch.cat([start[None, :2].cpu(), waypoints[:, :2].cpu()])
        self.rec.log(f"{e}/plan", rr.LineStrips2D([self.xy(line)], colors=PLAN, radii=0.1 * self.pc, draw_order=35.0))

    def log_path(self, episode: int, trajectory: torch.Tensor, success: bool, states: torch.Tensor | None = None) -> None:
        """The path the agent walked ``(T, 2)``, green on success, red on failure; with 3D walls
        (the ant) and its ``states (T, dim S)``, also the torso's path ``states[:, :3]`` in 3D."""
        self._tick()
        color = OK if success else FAIL
        self.rec.log(f"episodes/{episode}/path", rr.LineStrips2D([self.xy(trajectory[:, :2])], colors=color,
                                                                 radii=0.08 * self.pc, draw_order=36.0))
        if "torso3d" in self._views and states is not None:
            self.rec.log(f"episodes/{episode}/torso3d", rr.LineStrips3D([states[:, :3].cpu().numpy().astype(np.float32)],
                                                                       colors=color, radii=0.05))

    def close(self) -> Path:
        self.rec.flush()
        self.rec.disconnect()
        return self.path
