"""Committed runs' bits on more than one machine: the bytes in `results/`, and the SHA-256 of
each CSV that the same config gave on a machine whose arithmetic differs.

XLA compiles for the CPU it runs on, so a machine with another instruction set (AVX-512 or
not) can give other last bits from the same program: the committed runs were trained on one
machine and do not come out byte for byte on another. `results/bits_by_machine.json` holds,
per machine, the hashes its training of each listed run gave, each recorded with a commit whose
code reproduced the committed bytes on the machine that made them (so the code, not the
machine, is what a later difference measures). A retrained run keeps its bits if its files
are the committed bytes or one recorded machine's hashes, file for file
(`benchmarks/committed_bits.py` and `tests/test_committed_runs.py` ask `keeps_its_bits`).

A machine entry may also say `"batch_dependent": true`: there a seed's training log depends in
its last bits on how many seeds train beside it (seen on this project's AVX2 machine: a 3-seed
run split 2 + 1 over two workers), so a worker split keeps episodes and evaluations exactly but
the training log only to rounding (`batch_dependent_here`, tests/test_parallel.py).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
from pathlib import Path

from npvdqn.io.provenance import cpu_model

ROOT = Path(__file__).resolve().parents[3]
MACHINES_FILE = ROOT / "results" / "bits_by_machine.json"


def sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def recorded_machines() -> list[dict]:
    """Every machine of `bits_by_machine.json` (empty when there is none)."""
    if not MACHINES_FILE.is_file():
        return []
    return json.loads(MACHINES_FILE.read_text())["machines"]


def cpu_signature() -> str:
    """The processor's name and whether it has AVX-512, which XLA's CPU code depends on."""
    name, flags = cpu_model(), ""
    with contextlib.suppress(OSError):
        flags = next((line for line in Path("/proc/cpuinfo").read_text().splitlines()
                      if line.startswith("flags")), "")
    return f"{name}; avx512f: {'yes' if ' avx512f' in flags else 'no'}"


def batch_dependent_here() -> bool:
    """Whether this machine is recorded as one where a seed's last bits depend on its batch."""
    here = cpu_signature()
    return any(m.get("batch_dependent") and m.get("cpu_signature") == here
               for m in recorded_machines())


def run_key(run: Path) -> str:
    """A committed run's name in `bits_by_machine.json`: its folder relative to the root."""
    return Path(run).resolve().relative_to(ROOT).as_posix()


def keeps_its_bits(run: Path, retrained: Path, names: tuple[str, ...]) -> list[str]:
    """The files of `names` in which `retrained` matches neither the committed run's bytes nor
    any recorded machine's hashes of them (empty: the run kept its bits). A machine matches
    only as a whole: every file is the committed one, or every file one machine's."""
    committed = [n for n in names if (retrained / n).read_bytes() != (run / n).read_bytes()]
    if not committed:
        return []
    hashes = {n: sha256(retrained / n) for n in names}
    for machine in recorded_machines():
        if machine["runs"].get(run_key(run)) == hashes:
            return []
    return committed
