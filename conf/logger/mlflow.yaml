backend: mlflow
tracking_uri: null   # null: sqlite:///<project root>/mlflow.db
experiment: null     # null: the env name
run_name: null
