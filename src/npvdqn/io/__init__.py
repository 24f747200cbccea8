"""What a run reads and writes: run folders (tables, provenance, atomic writes), checkpoints,
TensorBoard logs and GIFs."""
