# No visualisation (costs nothing).
backend: none
