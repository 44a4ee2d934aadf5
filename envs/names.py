"""Names a config may give to the envs, importable without torch (the config checks run first)."""

PAIRS = ("rooms", "uniform", "mixed")  # the ant's start / goal draws (``AntMazeEnv(pairs=...)``; mixed: half each)
