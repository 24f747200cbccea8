"""The jobs: `npvdqn reproduce`, sweeps, the two studies and the speed benchmark (what they
run is `npvdqn.experiments.presets`)."""
