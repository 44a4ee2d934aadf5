"""TensorDict keys, in one place. Env keys follow TorchRL / gymnasium-robotics names."""

OBS = "observation"
ACHIEVED_GOAL = "achieved_goal"
DESIRED_GOAL = "desired_goal"
ACTION = "action"
REWARD = "reward"
DONE = "done"
TERMINATED = "terminated"
TRUNCATED = "truncated"
NEXT = "next"
IS_INIT = "is_init"
FAILED = "failed"  # the episode ended in a failure nothing can undo (an ant that flipped); optional

# Per-layer state of the hierarchical policy, carried from step to step by the collector.
HAC = "hac"


def layer_key(field: str, i: int) -> tuple[str, str]:
    """Key of one per-layer policy field, e.g. ``("hac", "goal_1")``.

    Fields: ``goal`` (layer i's goal), ``act`` (layer i's current action: a subgoal for layer
    i-1, or the primitive action for layer 0), ``attempt`` (index of that action in the layer's
    window of at most H), ``test`` (that subgoal is being tested), ``new`` (layer i chose a new
    action at this step; not carried).
    """
    return (HAC, f"{field}_{i}")


CARRIED_FIELDS = ("goal", "act", "attempt", "test")

# Keys of one layer's transitions in its replay buffer.
T_STATE = "state"
T_GOAL = "goal"
T_ACTION = "action"
T_REWARD = "reward"
T_NEXT_STATE = "next_state"
T_DONE = "done"  # terminal: no bootstrapping (goal reached, or subgoal-test penalty)
TRANSITION_KEYS = (T_STATE, T_GOAL, T_ACTION, T_REWARD, T_NEXT_STATE, T_DONE)
