"""What is run: the paper's experiments and the studies' suites, agents and cell configs
(`presets`). Below the analysis (which reads them to report) and the jobs (which run them)."""
