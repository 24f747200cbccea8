"""Where a compiled training step's work goes, by part: the counting half of profile_step.py.

This file imports the standard library and JAX only, so that it also runs in the Python that
runs PureJaxRL's `dqn.py` (old gymnax; no npvdqn there):

    PYTHON benchmarks/profile_hlo.py REQUEST_JSON

builds PureJaxRL's `jax.vmap(train)` from the copy at REQUEST_JSON's "path" with its "config",
and prints one JSON line: `profile(...)` of its training scan. Its code is not changed; its
parts are named from outside: the buffer's add, sample and can_sample, the environment
(FlattenObservationWrapper's step and reset) and the LogWrapper's episode statistics run under
named scopes, and optax.incremental_update (its target copy) too.

A part is the innermost of `PARTS` named in an op's name stack (jaxpr: the equation's; HLO:
the instruction's op_name); an op with none falls back on `fallback_part` (PureJaxRL's
unnamed ops). Counts are of the training scan's body only (the `lax.scan` over `steps`
environment steps; the while loop with that trip count in the compiled program):

- jaxpr: equations, nested ones (cond branches, jitted calls) counted where they sit;
- HLO: instructions outside fusions (parameters, tuples, get-tuple-element, constants and
  bitcasts left out; a while or conditional counts once, its computations' instructions
  where they sit), fusions among them, instructions inside fusions, while and conditional ops;
- flops (an estimate from the HLO shapes: 2·M·N·K per dot, one per output element of every
  other arithmetic op, fused or not);
- bytes (an estimate: operands read plus results written by every instruction outside
  fusions; an array with an axis of the replay's length, `storage_rows`, or of the scan's,
  `steps` (its stacked outputs), is counted only through what the instruction reads from or
  writes into it: a gather's result, a write's update, so that an in-place write is not
  counted as moving the whole array).

An instruction XLA made without an op_name (the CPU backend's dot fusions) takes its user's.

All of it counts a conditional's branches as if both ran; `profile` also gives XLA's own
cost_analysis of the whole compiled program.
"""

from __future__ import annotations

import importlib.util
import json
import math
import re
import sys
import types
from collections import Counter, defaultdict
from pathlib import Path

PARTS = ("keys", "acting", "environment", "replay_add", "records", "replay_sample", "learning",
         "target_copy")  # npvdqn.runners.step.PARTS
COLUMNS = PARTS + ("other",)
BYTES = {"pred": 1, "s8": 1, "u8": 1, "s16": 2, "u16": 2, "f16": 2, "bf16": 2, "s32": 4,
         "u32": 4, "f32": 4, "s64": 8, "u64": 8, "f64": 8, "c64": 8, "c128": 16}
ARRAY = re.compile(r"\b(" + "|".join(BYTES) + r")\[([\d,]*)\]")
NAME = re.compile(r"[A-Za-z_][\w.<>]*")
UNCOUNTED = {"parameter", "tuple", "get-tuple-element", "constant", "bitcast"}
NO_FLOPS = UNCOUNTED | {"while", "conditional", "call", "fusion", "broadcast", "reshape",
                        "transpose", "slice", "dynamic-slice", "dynamic-update-slice",
                        "concatenate", "copy", "gather", "scatter", "iota", "pad", "reverse",
                        "convert", "bitcast-convert", "custom-call", "after-all", "partition-id",
                        "replica-id", "copy-start", "copy-done", "rng-get-and-update-state"}
BENCH_CHILD = (Path(__file__).resolve().parents[1] / "src" / "npvdqn" / "jobs" / "bench"
               / "purejaxrl.py")


def part_of(path: str, fallback=None) -> str:
    """The innermost named part in a name stack, else `fallback(path)`, else "other"."""
    named = [name for name in NAME.findall(path) if name in PARTS]
    if named:
        return named[-1]
    return fallback(path) if fallback else "other"


def fallback_part(path: str) -> str:
    """A part for an op no named scope claims: the scan's stacked outputs are records (both
    programs); PureJaxRL's learning branch, key splits and ε-greedy acting by their names."""
    if "dynamic_update_index_in_dim" in path:
        return "records"
    if re.search(r"_threefry_split|random_split", path) and "cond/branch" not in path:
        return "keys"
    if "cond/branch_1_fun" in path:
        return "learning"
    if any(name in path for name in ("QNetwork", "_uniform", "_randint", "argmax", "clip")):
        return "acting"
    return "other"


# ---- jaxpr ----

def training_scan(jaxpr, steps: int):
    """The body (a ClosedJaxpr) of the one `scan` of length `steps`, searched depth first."""
    for eqn in jaxpr.eqns:
        if eqn.primitive.name == "scan" and eqn.params["length"] == steps:
            return eqn.params["jaxpr"]
        for sub in _subjaxprs(eqn):
            found = training_scan(sub[1], steps)
            if found is not None:
                return found
    return None


def _subjaxprs(eqn):
    """(path segment, jaxpr) of each jaxpr inside an equation."""
    out = []
    if eqn.primitive.name == "cond":
        return [(f"cond/branch_{i}_fun", b.jaxpr) for i, b in enumerate(eqn.params["branches"])]
    for key, value in eqn.params.items():
        inner = getattr(value, "jaxpr", value)
        if hasattr(inner, "eqns"):
            name = eqn.params.get("name", eqn.primitive.name)
            out.append((f"jit({name})" if eqn.primitive.name == "pjit" else key, inner))
    return out


def count_jaxpr(jaxpr, fallback=None, path: str = "") -> Counter:
    """Equations per part, nested ones counted once each where they sit."""
    counts = Counter()
    for eqn in jaxpr.eqns:
        here = f"{path}/{eqn.source_info.name_stack}"
        subs = _subjaxprs(eqn)
        if not subs:
            counts[part_of(f"{here}/{eqn.primitive.name}", fallback)] += 1
        for segment, sub in subs:
            counts += count_jaxpr(sub, fallback, f"{here}/{segment}")
    return counts


# ---- HLO ----

def _elements(dims: str) -> int:
    return math.prod(int(d) for d in dims.split(",") if d) if dims else 1


def _arrays(text: str) -> list[tuple[str, tuple[int, ...]]]:
    return [(t, tuple(int(d) for d in dims.split(",") if d)) for t, dims in ARRAY.findall(text)]


def _nbytes(arrays, storage_rows) -> int:
    return sum(BYTES[t] * math.prod(dims) for t, dims in arrays
               if not set(storage_rows) & set(dims))


def _balanced(text: str, start: int) -> int:
    """The index just past the bracket group that opens at text[start]."""
    depth = 0
    for i in range(start, len(text)):
        depth += text[i] in "({"
        depth -= text[i] in ")}"
        if depth == 0:
            return i + 1
    return len(text)


def parse_hlo(text: str) -> dict[str, list[dict]]:
    """Computation name -> its instructions: name, opcode, result and operand arrays, the
    computations it calls ({kind: [names]}), op_name and whether it is the root."""
    computations, current = {}, None
    for line in text.splitlines():
        head = re.match(r"^(?:ENTRY )?%(\S+) ", line)
        if head:
            current = computations.setdefault(head.group(1), [])
            continue
        found = re.match(r"^\s+(ROOT )?%(\S+) = ", line)
        if not found or current is None:
            continue
        rest = line[found.end():]
        end = _balanced(rest, 0) if rest.startswith("(") else rest.index(" ")
        result, rest = rest[:end], rest[end:].lstrip()
        opcode = re.match(r"[\w-]+", rest).group(0)
        close = _balanced(rest, len(opcode))
        operands, attrs = rest[len(opcode):close], rest[close:]
        calls = defaultdict(list)
        for kind, names in re.findall(
                r"\b(calls|body|condition|to_apply|true_computation|false_computation)=%([\w.\-]+)",
                attrs):
            calls[kind].append(names)
        branches = re.search(r"branch_computations=\{([^}]*)\}", attrs)
        if branches:
            calls["branches"] = [n.strip().lstrip("%") for n in branches.group(1).split(",")]
        op_name = re.search(r'op_name="([^"]*)"', attrs)
        current.append({"name": found.group(2), "opcode": opcode, "root": bool(found.group(1)),
                        "result": _arrays(result),
                        "operand_names": re.findall(r"%([\w.\-]+)", operands),
                        "calls": dict(calls), "op_name": op_name.group(1) if op_name else ""})
    for instrs in computations.values():
        result_of = {instr["name"]: instr["result"] for instr in instrs}
        for instr in instrs:  # operands are printed by name: their arrays are their results'
            instr["operands"] = [a for name in instr["operand_names"]
                                 for a in result_of.get(name, [])]
    return computations


def _inherit_op_names(computations) -> None:
    """An instruction XLA made without an op_name (the CPU backend's dot fusions) takes its
    first named user's, else its first named operand's, in the same computation."""
    for instrs in computations.values():
        named = {i["name"]: i["op_name"] for i in instrs if i["op_name"]}
        users = defaultdict(list)
        for instr in instrs:
            for name in instr["operand_names"]:
                users[name].append(instr["name"])
        for instr in instrs:
            if not instr["op_name"]:
                near = users[instr["name"]] + instr["operand_names"]
                instr["op_name"] = next((named[n] for n in near if n in named), "")


def training_while(computations, steps: int) -> dict:
    """The while instruction of trip count `steps` with the largest body."""
    text_of = {}
    for instrs in computations.values():
        for instr in instrs:
            if instr["opcode"] == "while":
                text_of[instr["name"]] = instr
    candidates = [i for i in text_of.values() if i.get("trip") == steps] or list(text_of.values())
    return max(candidates, key=lambda i: len(computations[i["calls"]["body"][0]]))


def _flops(instr) -> int:
    opcode = instr["opcode"]
    out = sum(math.prod(dims) for _, dims in instr["result"])
    if opcode == "dot":
        lhs = instr["operands"][0][1]
        contracted = re.search(r"lhs_contracting_dims=\{([\d,]*)\}", instr.get("attrs", ""))
        k = math.prod(lhs[int(d)] for d in contracted.group(1).split(",") if d) if contracted else 1
        return 2 * out * k
    return 0 if opcode in NO_FLOPS or opcode.startswith("all-") else out


def count_hlo(computations, body: str, fallback, storage_rows: int) -> Counter:
    """Per part: hlo (instructions outside fusions), fusions, fused (instructions inside
    them), while, conditional, flops and bytes (the module docstring's estimates)."""
    counts = Counter()

    def fused_flops(name):
        total = 0
        for instr in computations[name]:
            total += _flops(instr)
            for inner in instr["calls"].get("calls", []):
                total += fused_flops(inner)
        return total

    def fused_size(name):
        return sum(1 + sum(fused_size(c) for c in i["calls"].get("calls", []))
                   for i in computations[name] if i["opcode"] not in UNCOUNTED)

    def walk(name):
        for instr in computations[name]:
            opcode, part = instr["opcode"], part_of(instr["op_name"], fallback)
            if opcode in UNCOUNTED:
                continue
            counts[(part, "hlo")] += 1
            if opcode in ("while", "conditional", "call"):
                counts[(part, opcode)] += opcode != "call"
                for kind in ("body", "condition", "branches", "true_computation",
                             "false_computation", "to_apply"):
                    for called in instr["calls"].get(kind, []):
                        walk(called)
                continue
            if opcode == "fusion":
                counts[(part, "fusions")] += 1
                counts[(part, "fused")] += sum(fused_size(c) for c in instr["calls"]["calls"])
                counts[(part, "flops")] += sum(fused_flops(c) for c in instr["calls"]["calls"])
            else:
                counts[(part, "flops")] += _flops(instr)
            counts[(part, "bytes")] += (_nbytes(instr["operands"], storage_rows)
                                        + _nbytes(instr["result"], storage_rows))

    walk(body)
    return counts


def _add_trip_counts(text: str, computations) -> None:
    for instrs in computations.values():
        for instr in instrs:
            if instr["opcode"] == "while":
                line = re.search(rf"%{re.escape(instr['name'])} = .*", text).group(0)
                trip = re.search(r'"known_trip_count":\{"n":"(\d+)"\}', line)
                instr["trip"] = int(trip.group(1)) if trip else None
            if instr["opcode"] == "dot":
                line = re.search(rf"%{re.escape(instr['name'])} = .*", text).group(0)
                instr["attrs"] = line


def profile(function, args, *, steps: int, storage_rows: int, fallback=None, compiled=None
            ) -> dict:
    """Counts per part of `function(*args)`'s training scan (see the module docstring), and
    XLA's cost_analysis of the whole program. `compiled`: the program already compiled as
    the caller runs it (else `jax.jit(function)`)."""
    import jax

    body = training_scan(jax.make_jaxpr(function)(*args).jaxpr, steps)
    jaxpr_counts = count_jaxpr(body.jaxpr, fallback)
    compiled = compiled or jax.jit(function).lower(*args).compile()
    text = compiled.as_text()
    computations = parse_hlo(text)
    _add_trip_counts(text, computations)
    _inherit_op_names(computations)
    loop = training_while(computations, steps)
    hlo = count_hlo(computations, loop["calls"]["body"][0], fallback, (storage_rows, steps))
    table = {part: {"jaxpr": jaxpr_counts[part],
                    **{k: hlo[(part, k)] for k in ("hlo", "fusions", "fused", "while",
                                                    "conditional", "flops", "bytes")}}
             for part in COLUMNS}
    cost = compiled.cost_analysis()
    cost = cost[0] if isinstance(cost, list) else cost
    return {"parts": table, "program": {"flops": cost.get("flops"),
                                        "bytes_accessed": cost.get("bytes accessed"),
                                        "trip_count": loop.get("trip")}}


# ---- PureJaxRL, in its own Python ----

def _bench_child() -> types.ModuleType:
    spec = importlib.util.spec_from_file_location("npvdqn_bench_purejaxrl", BENCH_CHILD)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _scoped(name: str, function):
    import jax

    def run(*args, **kwargs):
        with jax.named_scope(name):
            return function(*args, **kwargs)
    return run


def name_purejaxrl_parts(module: types.ModuleType) -> None:
    """Run the script's buffer, environment, episode statistics and target copy under the
    named scopes of `PARTS`, by wrapping what it calls (its own code is left as it is)."""
    make_flat_buffer = module.fbx.make_flat_buffer

    def scoped_buffer(**kwargs):
        buffer = make_flat_buffer(**kwargs)
        return buffer.replace(add=_scoped("replay_add", buffer.add),
                              sample=_scoped("replay_sample", buffer.sample),
                              can_sample=_scoped("replay_sample", buffer.can_sample))

    class Environment(module.FlattenObservationWrapper):
        def step(self, *args, **kwargs):
            return _scoped("environment", super().step)(*args, **kwargs)

        def reset(self, *args, **kwargs):
            return _scoped("environment", super().reset)(*args, **kwargs)

    class Records(module.LogWrapper):
        def step(self, *args, **kwargs):
            return _scoped("records", super().step)(*args, **kwargs)

    module.fbx = types.SimpleNamespace(make_flat_buffer=scoped_buffer)
    module.FlattenObservationWrapper, module.LogWrapper = Environment, Records
    module.optax.incremental_update = _scoped("target_copy", module.optax.incremental_update)


def purejaxrl_profile(request: dict) -> dict:
    import jax

    module = _bench_child().load_script(request["path"])
    name_purejaxrl_parts(module)
    train = module.make_train(dict(request["config"]))  # make_train writes into its config
    keys = jax.random.split(jax.random.PRNGKey(0), request["seeds"])
    return profile(jax.vmap(train), (keys,), steps=request["config"]["TOTAL_TIMESTEPS"],
                   storage_rows=request["config"]["BUFFER_SIZE"], fallback=fallback_part)


if __name__ == "__main__":
    print(json.dumps(purejaxrl_profile(json.loads(sys.argv[1]))))
