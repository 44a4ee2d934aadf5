"""Every layer's Q-map for one goal, from a checkpoint (or the oracle): ``qmaps.png`` and ``recording.rrd``.

    python -m analysis.qmap checkpoint=<path|run id> goal=[9.5,9.5]      # or agent=oracle
"""

from __future__ import annotations

from pathlib import Path

import torch

from analysis.evaluate_run import load_agent
from analysis.qmap_probe import QMapProbe, default_qmap_goal, qmap_figure
from analysis.rerun_viz import RerunRecorder
from hac.factory import build_checked


def qmap_from_config(cfg, out_dir: str | Path) -> dict:
    """What ``python -m analysis.qmap`` does: load the agent, map every layer for one goal, write
    ``qmaps.png`` and ``recording.rrd`` in ``out_dir``; returns the rank correlations."""

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(cfg.num_threads)
    agent, spec, source = load_agent(cfg, out_dir)
    env = build_checked(spec, 1, cfg.seed)
    goal = torch.tensor(list(cfg.goal), dtype=torch.float32) if cfg.goal is not None else default_qmap_goal(env)
    probe = QMapProbe(env.walls, goal, env.geodesic, int(cfg.per_cell), env.to_cells, env.from_cells)
    q, corr = probe(agent)
    H = int(agent.H)
    png = qmap_figure(q, probe.geodesic, probe.goal_cells, H, probe.per_cell, out_dir / "qmaps.png", corr)
    rec = RerunRecorder(out_dir / "recording.rrd", env.walls, agent.k, H, probe.per_cell, to_cells=env.to_cells)
    rec.log_geodesic(probe.geodesic)
    rec.log_qmaps(0, q, goal, corr)
    rrd = rec.close()
    return {"agent": source, "goal": goal.tolist(), "rank_corr": corr, "png": str(png), "rrd": str(rrd)}


if __name__ == "__main__":
    import hydra
    from hydra.core.hydra_config import HydraConfig

    from hac.config import register_resolvers

    register_resolvers()

    @hydra.main(config_path="../conf", config_name="qmap", version_base="1.3")
    def _main(cfg) -> None:
        r = qmap_from_config(cfg, HydraConfig.get().runtime.output_dir)
        print(f"goal {r['goal']}  rank correlation of -Q with the geodesic distance, per layer: "
              + ", ".join(f"{c:.3f}" for c in r["rank_corr"]))
        print(f"wrote {r['png']} and {r['rrd']}")

    _main()
