"""Hierarchical Actor-Critic (Levy et al. 2019): layers, the hierarchical policy, training."""

from omegaconf import OmegaConf


def horizon_for(max_steps: int, layers: int) -> int:
    """The smallest H with ``H ** layers >= max_steps``: the per-layer horizon that lets ``layers``
    layers span an episode (config: ``agent.H: ${hac_horizon:${env.max_steps},${layers}}``)."""
    max_steps, layers = int(max_steps), int(layers)
    if max_steps < 1 or layers < 1:
        raise ValueError(f"hac_horizon needs max_steps >= 1 and layers >= 1, got {max_steps}, {layers}")
    h = max(1, round(max_steps ** (1 / layers)))
    while h**layers < max_steps:
        h += 1
    while h > 1 and (h - 1) ** layers >= max_steps:
        h -= 1
    return h


OmegaConf.register_new_resolver("hac_horizon", horizon_for, replace=True)
