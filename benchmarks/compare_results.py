"""Compare the JSON results of two runs of the same benchmarks, value by value.

    python benchmarks/compare_results.py OLD_RESULTS_DIR NEW_RESULTS_DIR NAME.json [...]
        [--label-old TEXT] [--label-new TEXT] [--out FILE.md]

Every number and string of each NAME.json is compared exactly (floats to the bit, as JSON
keeps them: repr round-trips), skipping keys that hold run times (any key containing 'time' or
ending in 'wall_s') or run metadata ('meta', 'figures': output paths, 'fingerprint': the
code's hash), which differ from run to run and tree to tree. Used to show that a change of
code structure leaves results unchanged: run the benchmarks on both trees on the same
machine, then this. Writes a table (one row per file: values compared, values that differ,
the first differences) to --out, default benchmarks/results/result_equality.md.
"""
import argparse
import json
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_common import RESULTS  # noqa: E402


# run metadata, not results: where the figures went, what code made the run
METADATA = ("meta", "figures", "fingerprint")


def _skip(key):
    return "time" in key or key.endswith("wall_s") or key in METADATA


def compare(a, b, path=""):
    """(number of leaf values compared, [(path, old, new)] that differ)."""
    if isinstance(a, dict) and isinstance(b, dict):
        n, diff = 0, []
        for k in sorted(set(a) | set(b)):
            if _skip(k):
                continue
            if k not in a or k not in b:
                diff.append((f"{path}/{k}", a.get(k, "<absent>"), b.get(k, "<absent>")))
                continue
            m, d = compare(a[k], b[k], f"{path}/{k}")
            n, diff = n + m, diff + d
        return n, diff
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return 1, [(path + "/len", len(a), len(b))]
        n, diff = 0, []
        for i, (u, v) in enumerate(zip(a, b)):
            m, d = compare(u, v, f"{path}[{i}]")
            n, diff = n + m, diff + d
        return n, diff
    return 1, ([] if a == b or (a != a and b != b) else [(path, a, b)])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("old")
    ap.add_argument("new")
    ap.add_argument("names", nargs="+")
    ap.add_argument("--label-old", default="old")
    ap.add_argument("--label-new", default="new")
    ap.add_argument("--out", default=os.path.join(RESULTS, "result_equality.md"))
    args = ap.parse_args()
    lines = ["# Results of two code trees compared value by value", "",
             f"`python benchmarks/compare_results.py` on {', '.join(args.names)}: "
             f"{args.label_old} against {args.label_new}, both run on the same machine. "
             "Every value compared exactly (floats as JSON stores them, to the bit); keys "
             "holding run times, output paths or code hashes are skipped.", "",
             "| file | values compared | values that differ | first differences |",
             "|---|---:|---:|---|"]
    bad = 0
    for name in args.names:
        with open(os.path.join(args.old, name)) as fh:
            a = json.load(fh)
        with open(os.path.join(args.new, name)) as fh:
            b = json.load(fh)
        n, diff = compare(a, b)
        bad += len(diff)
        first = "; ".join(f"{p}: {x!r} -> {y!r}" for p, x, y in diff[:3]) or "-"
        lines.append(f"| {name} | {n} | {len(diff)} | {first} |")
    with open(args.out, "w") as fh:
        fh.write("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
