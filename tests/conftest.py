from pathlib import Path

import pytest
import torch

from hac.config import register_resolvers

ROOT = Path(__file__).resolve().parents[1]
register_resolvers()  # the tests compose configs (conf/tuning/ant.yaml's agent.H uses it)


@pytest.fixture(autouse=True)
def _one_thread():
    torch.set_num_threads(1)


@pytest.fixture
def conf_dir() -> str:
    return str(ROOT / "conf")
