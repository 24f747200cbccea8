"""The analysis of finished runs: statistics, the report and the figures.

Everything here reads run folders (`npvdqn.io.folders.read_run`) and never trains; training never
imports it (the layering contract in tests/test_layers.py checks both).
"""
