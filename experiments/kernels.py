"""Where one chunk call's device time goes: the profile and optimized HLO that
`experiments/bench.py --dump DIR` wrote, joined instruction by instruction.

    python experiments/kernels.py DIR [--seeds 10] [--out kernels.md [--force]]

Each device event of the profile (a GPU kernel, or on a CPU an XLA thunk) names
the HLO instruction it ran (`args.hlo_op`, else the event name). The instruction's
computation in the dump says which loop body it belongs to (the update block, the
env step, ...), and its `op_name` metadata which source op made it; the source ops
are put into a few buckets (rng, forward, backward, optimizer and Polyak, replay,
...). Prints a Markdown table of time and launches per computation and per
bucket; --out FILE.md writes it there, and its numbers to FILE.json. Run it on
the device machine and bring back only its output: the raw profile is tens of MB.
"""

from __future__ import annotations

import collections
import gzip
import json
import re
import sys
from pathlib import Path

from jbtd3 import logio

# (bucket, regex on the instruction's op_name metadata), first match wins
BUCKETS = [
    ("rng", r"threefry|_randint|_normal|_uniform|random_bits|random_split|fold_in"),
    ("backward", r"transpose\(jvp"),
    ("forward (grad path)", r"jvp\("),
    ("replay gather", r"/gather|dynamic_slice"),
    ("buffer / stack writes", r"dynamic_update_slice|scatter"),
    ("env step", r"brax|mjx|mujoco|pipeline|_step|smooth|solver|collision|forward/"),
    ("optimizer + Polyak (add/mul/div/sqrt)", r"/(add|mul|div|sqrt|pow|sub|integer_pow|rsqrt)$"),
    ("matmul", r"dot_general"),
    ("select / where", r"select_n|_where"),
    ("reductions", r"reduce_"),
]
TRIVIAL = {"parameter", "get-tuple-element", "tuple", "constant", "bitcast", "after-all",
           # containers: their events enclose their bodies' kernels (counted once there)
           "while", "conditional", "call"}


def parse_hlo(text: str) -> dict:
    """instruction name -> (computation, opcode, op_name)."""
    table, comp = {}, None
    for line in text.splitlines():
        head = re.match(r"^(?:ENTRY )?%?([\w.\-]+) .*\{$", line)
        if head and not line.startswith(" "):
            comp = head.group(1)
            continue
        m = re.match(r"^\s+(?:ROOT )?%?([\w.\-]+) = .*?\b([a-z][a-z\-]*)\(", line)
        if comp is None or not m:
            continue
        meta = re.search(r'op_name="([^"]*)"', line)
        table[m.group(1)] = (comp, m.group(2), meta.group(1) if meta else "")
    return table


def labels(table: dict) -> dict:
    """computation -> a hint of what it is, from its instructions' source ops
    (XLA's region names say nothing): gradients, buffer writes, rng."""
    seen = {}
    for comp, _, op_name in table.values():
        s = seen.setdefault(comp, set())
        if "transpose(jvp" in op_name:
            s.add("gradients")
        if re.search(r"scatter|dynamic_update_slice", op_name):
            s.add("buffer/stack writes")
        if re.search(r"threefry|_uniform|_normal|_randint", op_name):
            s.add("rng")
    return {c: ", ".join(sorted(v)) for c, v in seen.items()}


def bucket(opcode: str, op_name: str) -> str:
    if opcode == "custom-call":
        return "matmul"
    if opcode in ("copy", "copy-start", "copy-done"):
        return "copies"
    for name, pattern in BUCKETS:
        if re.search(pattern, op_name):
            return name
    return "other"


def device_events(trace: dict) -> list[dict]:
    """Complete events of the GPU streams, or of the host if there is no device."""
    events = trace["traceEvents"] if isinstance(trace, dict) else trace
    procs = {e["pid"]: e["args"]["name"] for e in events
             if e.get("ph") == "M" and e.get("name") == "process_name"}
    gpu = {p for p, n in procs.items() if "GPU" in n or ("device:" in n and "host" not in n)}
    keep = gpu or set(procs)
    return [e for e in events if e.get("ph") == "X" and e.get("pid") in keep]


def split(events: list[dict], table: dict) -> dict:
    """Sum of durations (us) and counts per computation and per bucket, over the
    events that name an HLO instruction of the dump."""
    per_comp = collections.defaultdict(lambda: [0.0, 0])
    per_bucket = collections.defaultdict(lambda: [0.0, 0])
    unmatched = collections.defaultdict(lambda: [0.0, 0])
    matched = 0
    for e in events:
        op = (e.get("args") or {}).get("hlo_op") or e.get("name", "")
        if op not in table:  # GPU kernel names write the instruction's last "." as "_"
            op = re.sub(r"_(\d+)$", r".\1", op)
        if op not in table:
            u = unmatched[e.get("name", "?")[:60]]
            u[0] += float(e.get("dur", 0.0))
            u[1] += 1
            continue
        comp, opcode, op_name = table[op]
        if opcode in TRIVIAL:
            continue
        dur = float(e.get("dur", 0.0))
        matched += 1
        for acc, k in ((per_comp, comp), (per_bucket, bucket(opcode, op_name))):
            acc[k][0] += dur
            acc[k][1] += 1
    top = dict(sorted(unmatched.items(), key=lambda kv: -kv[1][0])[:15])
    return {"computations": dict(per_comp), "buckets": dict(per_bucket), "events": matched,
            "unmatched_us": sum(v[0] for v in unmatched.values()), "unmatched_top": top}


def table_md(title: str, rows: dict, total: float, hints: dict | None = None) -> list[str]:
    extra = " contains |" if hints is not None else ""
    out = [f"| {title} | device time ms | share | launches | mean us |{extra}",
           "|---|---|---|---|---|" + ("---|" if hints is not None else "")]
    for k, (dur, n) in sorted(rows.items(), key=lambda kv: -kv[1][0]):
        hint = f" {hints.get(k, '')} |" if hints is not None else ""
        out.append(f"| {k} | {dur / 1e3:.2f} | {dur / max(total, 1e-9):.1%} | {n:,} "
                   f"| {dur / max(n, 1):.2f} |{hint}")
    return out


def main(argv=None) -> int:
    p = logio.OneLineParser(description=__doc__.split("\n\n")[0], name="kernels")
    p.add_argument("dir")
    p.add_argument("--seeds", type=int, default=0,
                   help="seed count of the dump (default: the only one)")
    p.add_argument("--out", default="",
                   help="a .md file for the tables (its .json beside it gets the numbers)")
    p.add_argument("--force", action="store_true", help="replace --out files already there")
    a = p.parse_args(argv)
    d = Path(a.dir)
    problem = a.out and logio.out_file_problem(a.out, ".md", a.force, beside=(".json",))
    if not d.is_dir():
        problem = (f"{str(d)!r}: " + ("a file, not a folder" if d.exists() else "no such folder")
                   + " (bench.py --dump DIR writes one)")
    if problem:
        print(f"kernels: error: {problem}", file=sys.stderr)
        return 2
    dumps = sorted(d.glob(f"chunk_s{a.seeds or '*'}.hlo.txt.gz"))
    if len(dumps) != 1:
        print(f"kernels: error: expected one chunk_s{a.seeds or 'N'}.hlo.txt.gz in {d}, found "
              f"{len(dumps)} (pass --seeds)", file=sys.stderr)
        return 2
    seeds = dumps[0].name.split("_s")[1].split(".")[0]
    traces = sorted((d / f"profile_s{seeds}").rglob("*.trace.json.gz"))
    if not traces:
        print(f"kernels: error: no profile_s{seeds}/**/*.trace.json.gz in {d}", file=sys.stderr)
        return 2
    try:
        table = parse_hlo(gzip.open(dumps[0], "rt").read())
        res = split(device_events(json.load(gzip.open(traces[-1], "rt"))), table)
    except (OSError, EOFError, UnicodeDecodeError, ValueError, AttributeError, TypeError,
            KeyError) as e:
        # (a damaged dump: not gzip, cut short, not JSON, or not a trace's events)
        print(f"kernels: error: cannot read the dump in {d} ({type(e).__name__}: "
              f"{' '.join(str(e).split())[:200]})", file=sys.stderr)
        return 2
    total = sum(v[0] for v in res["computations"].values())
    lines = [f"Device time of one profiled chunk call ({seeds} seeds; {res['events']:,} events "
             f"matched to HLO instructions, {total / 1e3:.1f} ms in all; "
             f"{res['unmatched_us'] / 1e3:.1f} ms in events naming no instruction of the dump: "
             "host events, or kernels run inside command buffers without their HLO name)", ""]
    lines += table_md("computation (loop body)", res["computations"], total, labels(table)) + [""]
    lines += table_md("source bucket", res["buckets"], total) + [""]
    lines += table_md("unmatched event", res["unmatched_top"], res["unmatched_us"])
    text = "\n".join(lines) + "\n"
    print(text)
    if a.out:
        Path(a.out).write_text(text)
        Path(a.out).with_suffix(".json").write_text(json.dumps(res, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
