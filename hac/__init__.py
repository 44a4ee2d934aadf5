"""Hierarchical Actor-Critic (Levy et al. 2019): layers, the hierarchical policy, training."""
