"""Fingerprints of short sync, inline training runs: a hash of the final weights and the test curve.

    python bench/fingerprint.py --out a.json                  # this checkout
    PYTHONPATH=<other checkout> python bench/fingerprint.py --out b.json
    python bench/fingerprint.py --compare a.json b.json       # same hashes: bit-identical runs

For refactors that must not change behaviour: the point maze with stacked updates (DDPG and TD3),
with per-layer updates, and a tiny ant run (per-layer updates, relative inputs). The configs come
from the ``conf/`` of the checkout whose ``analysis`` package is imported.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import tempfile
from pathlib import Path

RUNS = {
    "point": ["train.total_steps=24000", "train.eval_every=8000"],
    "point_td3": ["agent=td3", "train.total_steps=16000", "train.eval_every=8000"],
    "point_nostack": ["train.stacked_updates=false", "train.total_steps=16000", "train.eval_every=8000"],
    "ant": ["env=ant", "debug=ci", "train.total_steps=3200", "train.learning_starts=1000", "train.updates_per_batch=20",
            "env.max_steps=100"],
}
FIXED = ["logger=none", "train.progress=false", "train.collector=sync", "train.evaluator=inline", "seed=3"]


def fingerprint(overrides: list[str]) -> dict:
    from hydra import compose, initialize_config_dir

    import analysis
    from analysis.train_run import build_trainer

    try:  # older checkouts register the resolver on import
        from hac.config import register_resolvers
        register_resolvers()
    except ImportError:
        pass
    conf = Path(analysis.__file__).resolve().parents[1] / "conf"
    with initialize_config_dir(str(conf), version_base="1.3"):
        cfg = compose("train", overrides=[*FIXED, *overrides])
    with tempfile.TemporaryDirectory() as out:
        trainer = build_trainer(cfg, out)
        res = trainer.run()
        digest = hashlib.sha256()
        for _, v in sorted(trainer.agent.state_dict().items()):
            digest.update(v.detach().cpu().contiguous().numpy().tobytes())
    return {"weights": digest.hexdigest()[:16], "curve": [[p.env_steps, p.success] for p in res.curve],
            "env_steps": res.env_steps, "wall_time": round(res.wall_time, 1)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out")
    ap.add_argument("--compare", nargs=2, metavar="JSON")
    args = ap.parse_args()
    if args.compare:
        a, b = (json.loads(Path(p).read_text()) for p in args.compare)
        for name in a:
            same = a[name]["weights"] == b[name]["weights"] and a[name]["curve"] == b[name]["curve"]
            print(f"{name}: {'identical' if same else 'DIFFERENT'}")
        return
    report = {}
    for name, overrides in RUNS.items():
        report[name] = fingerprint(overrides)
        print(name, report[name], flush=True)
    if args.out:
        Path(args.out).write_text(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
