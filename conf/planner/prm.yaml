# A roadmap from the replay buffer ("Search on the Replay Buffer"): nodes from a layer's buffer,
# edges where the layer's learned distance is below max_dist, shortest paths, closed-loop waypoints.
name: prm
n_nodes: 1000
max_dist: 4.0           # in the layer's own actions to go (1 - Q; Q is bounded to [-H, 0])
layer: auto             # whose buffer, distance and execution; auto (ours): the lowest layer whose roadmap holds together
                        # (>= `connected` of its nodes in one strongly connected component), else the next one up: layer 0 on
                        # every test maze, FourRooms x1 and trained FourRooms, layer 1 on the oracle's 55x55 FourRooms
connected: 0.95         # layer=auto: the share of the roadmap's nodes its largest strongly connected component must hold
ensemble_reduce: min    # pessimistic over a critic ensemble
pairs_per_iteration: 65536  # roadmap distances per budget iteration (its nodes are drawn with evaluate's seed)
sparsify: 1.1           # ours (after Sparse Graphical Memory): a buffer state joins the roadmap only if no node is within this
                        # many actions of it both ways (two trained FourRooms runs: 67-72 of 1000 states kept, the roadmap 5-10x
                        # faster, success 0.94 / 0.92 against 0.92 / 0.94 with all; 1.5 kept 45-53 and lost 12 points on one);
                        # null: every drawn state is a node (SoRB). On a maze far larger than layer 0's reach use null: on the
                        # oracle's 55x55 FourRooms 1.1 kept 419 of 1000 states and the roadmap fell apart at max_dist 4 (15 of
                        # 30 cross-room plans approximate; null: 30 exact, max_dist 4.5: 30 exact but trained FourRooms .92
                        # against .94 on 200 pairs)
sparsify_chunk: 128     # candidates per batched pass while sparsifying
prune_by_reach: true    # ours: the critic scores only pairs the env's speed limit lets be an edge (the actions 1 - Q < max_dist
                        # can count, with the critic's discount, x one action's reach + the threshold, per axis): the oracle's 55x55 FourRooms roadmap in 2.2 s instead of 84 s, the same plans; trained FourRooms
                        # (11x11, where most pairs are within reach): the same success (0.94 dense, 0.98 sparsified); false: every pair
