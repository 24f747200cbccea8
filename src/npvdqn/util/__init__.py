"""Leaf helpers every layer may use: the compilation cache, a folder's lock, reaching a Ray
cluster."""
