# A roadmap from the replay buffer ("Search on the Replay Buffer"): nodes from a layer's buffer,
# edges where the layer's learned distance is below max_dist, shortest paths, closed-loop waypoints.
name: prm
n_nodes: 1000
max_dist: 4.0           # in the layer's own actions to go (1 - Q; Q is bounded to [-H, 0])
layer: 0                # whose buffer, distance and execution
ensemble_reduce: min    # pessimistic over a critic ensemble
pairs_per_iteration: 65536  # roadmap distances per budget iteration (its nodes are drawn with evaluate's seed)
sparsify: 1.1           # ours (after Sparse Graphical Memory): a buffer state joins the roadmap only if no node is within this
                        # many actions of it both ways (two trained FourRooms runs: 67-72 of 1000 states kept, the roadmap 5-10x
                        # faster, success 0.94 / 0.92 against 0.92 / 0.94 with all; 1.5 kept 45-53 and lost 12 points on one);
                        # null: every drawn state is a node (SoRB). On a maze far larger than layer 0's reach add sparsify_edges:
                        # on the oracle's 55x55 FourRooms 1.1 kept 419 of 1000 states and the roadmap fell apart at max_dist 4
                        # (16 strongly connected pieces, 15 of 30 cross-room plans approximate; null: 30 exact, max_dist 4.5:
                        # 30 exact but trained FourRooms .92 against .94 on 200 pairs)
sparsify_chunk: 128     # candidates per batched pass while sparsifying
sparsify_edges: false   # ours: a state is left out only if its near node also has every edge it has, to and from the nodes so
                        # far (no edge among them lost). Oracle 55x55 FourRooms: 636 nodes in one strongly connected piece, 30 of 30 exact
                        # (no faster than null there: bench/prm_sparsify.py). Off by default: on a trained FourRooms agent the
                        # learned distances' margins kept 503 states (plain: 58; all 50 of 50 exact; built in 1.1 s against 0.2 s)
prune_by_reach: true    # ours: the critic scores only pairs the env's speed limit lets be an edge ((ceil(max_dist) - 1) x one
                        # action's reach + the threshold, per axis): the oracle's 55x55 FourRooms roadmap in 2.2 s instead of 84 s, the same plans; trained FourRooms
                        # (11x11, where most pairs are within reach): the same success (0.94 dense, 0.98 sparsified); false: every pair
