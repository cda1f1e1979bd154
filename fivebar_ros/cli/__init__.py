"""Command-line tools: fivebar-sim, fivebar-singularity-map, fivebar-trial, fivebar-plot."""
