"""The jobs: the paper's experiments and the studies' suites (`presets`), `npvdqn reproduce`,
sweeps, the two studies and the speed benchmark."""
