"""A training recording in Rerun's real viewer (headless): every view of the stored blueprint is
there, nothing fails to show, and the Q-map tab shows a Q-map. Skipped where no viewer can
render (no Vulkan adapter: install Mesa's lavapipe, Debian ``mesa-vulkan-drivers``)."""

import json
import shutil

import matplotlib.image as mpimg
import pytest
from hydra import compose, initialize_config_dir

from analysis.train_run import train_from_config
from analysis.viewer_check import NO_ADAPTER, main


def test_training_recording_opens_in_the_viewer_with_its_layout(conf_dir, tmp_path, monkeypatch):
    if shutil.which("rerun") is None:
        pytest.skip("no rerun viewer on PATH")
    monkeypatch.setenv("WGPU_BACKEND", "vulkan")
    with initialize_config_dir(conf_dir, version_base="1.3"):
        cfg = compose("train", overrides=["debug=ci", "viz=rerun", "viz.per_cell=2"])
    train_from_config(cfg, tmp_path / "run")
    out = tmp_path / "shots"
    rc = main([str(tmp_path / "run" / "recording.rrd"), "--out", str(out), "--port", "9891", "--views", "Q layer 0"])
    if rc == NO_ADAPTER:
        pytest.skip("the headless viewer cannot render here (no Vulkan adapter)")
    report = json.loads((out / "report.json").read_text())
    assert rc == 0 and report["errors"] == []
    assert {v["name"] for v in report["views"]} == {"maze", "Q layer 0", "Q layer 1", "Q layer 2", "geodesic (oracle)", "curves"}
    assert report["time_cursor"] == {"timeline": "env_steps", "time": cfg.train.total_steps}
    q0 = mpimg.imread(out / report["screenshots"]["Q layer 0"])[..., :3]
    # a colour-mapped Q-map fills the view; without it ~94% of the pixels are the dark background
    # (a colour count is no test: the goal's and walls' anti-aliased edges alone give ~200 colours)
    assert (q0.max(-1) < 0.1).mean() < 0.5
    whole = mpimg.imread(out / "viewer.png")
    assert whole.shape[0] > 500 and whole.std() > 0.05
