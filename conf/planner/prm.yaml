# A roadmap from the replay buffer ("Search on the Replay Buffer"): nodes from a layer's buffer,
# edges where the layer's learned distance is below max_dist, shortest paths, closed-loop waypoints.
name: prm
n_nodes: 1000
max_dist: 4.0           # in the layer's own actions to go (1 - Q; Q is bounded to [-H, 0])
layer: 0                # whose buffer, distance and execution
ensemble_reduce: min    # pessimistic over a critic ensemble
pairs_per_iteration: 65536  # roadmap distances per budget iteration (its nodes are drawn with evaluate's seed)
