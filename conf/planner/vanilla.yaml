# Vanilla HAC: the trained hierarchy run reactively from the top layer, no plan (the baseline).
name: vanilla
