"""The printed tables of `npvdqn bench`: one round's rows, and the summary over rounds."""

from __future__ import annotations

from npvdqn.jobs.bench.arithmetic import format_share


def _table(columns: tuple[str, ...], rows: list[tuple]) -> list[str]:
    """A markdown table; columns named with a trailing ":" are right-aligned."""
    names = [c.rstrip(":") for c in columns]
    rules = ["---:" if c.endswith(":") else "---" for c in columns]
    return ["| " + " | ".join(cells) + " |" for cells in
            (names, rules, *[[str(cell) for cell in row] for row in rows])]


def _broken_line(broken: list[str]) -> list[str]:
    if not broken:
        return []
    return [f"BROKEN MEASUREMENT: {len(broken)} row(s) above 100% of the matmul rate they were "
            f"divided by ({', '.join(broken)}): that rate was mismeasured (load on the "
            "machine?), so no share of it is valid; rerun on a quiet machine"]


def round_table(summary: dict) -> str:
    def sps(r):
        return f"{r['sps']:,.0f} ({r['sps_min']:,.0f}-{r['sps_max']:,.0f})"

    lines = [f"npvdqn bench: {summary['steps']:,} steps per seed, median of "
             f"{summary['repeats']}, {summary['cpu_count']} cores, load "
             f"{summary['load_before'][0]:.2f} -> {summary['load_after'][0]:.2f}",
             f"evaluations in the timed runs: {summary['evaluations']}"]
    lines += [f"matmul rate, {p['bed']} network, batch {p['batch']}, {p['processes']} "
              f"process(es): {p['gflops']:.1f} GFLOP/s (median of {p['repetitions']} fresh "
              f"starts, {p['gflops_min']:.1f}-{p['gflops_max']:.1f})" for p in summary["peaks"]]
    rows = [(r["settings"], r["env"], r["variant"], r["seeds"], r["workers"], "one", sps(r),
             f"{r['compile_seconds']:.1f}", f"{r['gflops']:.1f}",
             format_share(r["flops_fraction"], r["share_valid"])) for r in summary["rows"]]
    rows += [(r["settings"], "cartpole", "PureJaxRL DQN" + " *" * r["best"], r["seeds"], 1,
              r["threads"], sps(r), f"{r['compile_seconds']:.1f}", "-", "-")
             for r in summary["purejaxrl"]]
    if summary["sb3"]:
        rows.append(("issue", "cartpole", "SB3 DQN (PyTorch)", 1, 1, "torch: 1",
                     sps(summary["sb3"]), "-", "-", "-"))
    lines += _table(("settings", "bed", "variant", "seeds:", "procs:", "threads",
                     "steps/s (range):", "compile s:", "GFLOP/s:", "of peak:"), rows)
    if summary["purejaxrl"]:
        lines.append("* the faster of PureJaxRL's two thread settings, the one compared "
                     f"(jax {summary['purejaxrl'][0]['jax']}, gymnax "
                     f"{summary['purejaxrl'][0]['gymnax']})")
    else:
        lines.append("PureJaxRL: not timed (--purejaxrl PATH/TO/purejaxrl/dqn.py)")
    if summary["sb3"]:
        lines.append("SB3: the issue's DQN settings (sb3_settings in --json), one torch "
                     f"thread; not matched: {'; '.join(summary['sb3_unmatched'])}")
    else:
        lines.append(f"SB3: {summary['sb3_status']}")
    lines += _broken_line(summary["broken_shares"])
    lines += [f"same-round ratio {name}: {ratio:.2f}" for name, ratio in summary["ratios"].items()]
    return "\n".join(lines)


def rounds_table(summary: dict) -> str:
    def spread(s, digits=0):
        return f"{s['median']:,.{digits}f} ({s['min']:,.{digits}f}-{s['max']:,.{digits}f})"

    lines = [f"npvdqn bench: {summary['rounds']} rounds, each a fresh process; median over "
             "the rounds (min-max)"]
    lines += [f"matmul rate, {p['bed']} network, batch {p['batch']}, {p['processes']} "
              f"process(es): {spread(p['gflops'], 1)} GFLOP/s" for p in summary["peaks"]]
    rows = [(r["settings"], r["env"], r["variant"], r["seeds"], r["workers"], "one",
             spread(r["sps"]), format_share(r["flops_fraction"], r["share_valid"]))
            for r in summary["rows"]]
    rows += [(r["settings"], "cartpole", "PureJaxRL DQN", r["seeds"], 1, r["threads"],
              spread(r["sps"]), "-") for r in summary["purejaxrl"]]
    if summary["sb3"]:
        rows.append(("issue", "cartpole", "SB3 DQN (PyTorch)", 1, 1, "torch: 1",
                     spread(summary["sb3"]), "-"))
    lines += _table(("settings", "bed", "variant", "seeds:", "procs:", "threads",
                     "steps/s, median (min-max) of rounds:", "of peak (median):"), rows)
    lines += _broken_line(summary["broken_shares"])
    lines += [f"same-round ratio {name}: median {s['median']:.2f} (min {s['min']:.2f}, max "
              f"{s['max']:.2f}; rounds: {', '.join(f'{v:.2f}' for v in s['values'])})"
              for name, s in summary["ratios"].items()]
    return "\n".join(lines)
