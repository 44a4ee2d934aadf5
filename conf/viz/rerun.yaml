# Stream to a Rerun recording in the run's folder (recording.rrd; id = the MLflow run id):
# training: every layer's Q-map at each test run; evaluation: trees, roadmaps, plans, walked paths.
# Open it with: rerun outputs/<...>/recording.rrd
backend: rerun
per_cell: 4        # Q-map pixels per maze cell and axis
goal: null         # Q-map goal [row, col]; null: the free cell farthest from the first free cell
every: 1           # Q-maps at every this many-th test run
test_episodes: 3   # training: the paths of this many test episodes at each test run (the ant: also its torso in 3D)
episodes: 10       # evaluation: how many episodes to record (trees can be large)
