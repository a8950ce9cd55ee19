"""Side by side: two `soac bench` summary.json files (before, after): per-seed errors, run
times, and the medians. Usage: compare.py BEFORE/summary.json AFTER/summary.json"""

import json
import statistics
import sys


def runs(path):
    d = json.load(open(path))
    return {r["seed"]: r for r in d["runs"] if r["method"] == "soac"}, d["medians"]["soac"]


def main():
    (b, bm), (a, am) = runs(sys.argv[1]), runs(sys.argv[2])
    print("| seed | sensor | before (°, cm, ms) | after (°, cm, ms) |")
    print("| ---: | --- | --- | --- |")
    for seed in sorted(b):
        for sid in sorted(b[seed]["errors"]):
            x, y = b[seed]["errors"][sid], a[seed]["errors"][sid]
            f = lambda e: f"{e['rotation_deg']:.3f}, {e['translation_cm']:.2f}, {e['time_ms']:.2f}"
            print(f"| {seed} | {sid} | {f(x)} | {f(y)} |")
    print()
    print("| sensor | median before (°, cm, ms) | median after (°, cm, ms) |")
    print("| --- | --- | --- |")
    for sid in bm:
        f = lambda e: f"{e['rotation_deg']:.3f}, {e['translation_cm']:.2f}, {e['time_ms']:.2f}"
        print(f"| {sid} | {f(bm[sid])} | {f(am[sid])} |")
    print()
    tb = [b[s]["runtime_s"] for s in sorted(b)]
    ta = [a[s]["runtime_s"] for s in sorted(a)]
    print("run time (s), seeds in order: before", ", ".join(f"{t:.0f}" for t in tb),
          f"(median {statistics.median(tb):.0f}); after", ", ".join(f"{t:.0f}" for t in ta),
          f"(median {statistics.median(ta):.0f})")


if __name__ == "__main__":
    main()
