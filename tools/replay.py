#!/usr/bin/env python3
"""Replays a run file at its recording rate, as the robot's logger would write it.

    python3 tools/replay.py RUN.csv [--rate HZ] [--out FILE] | checkup watch --model M -

Writes the header at once, then one data line every 1/HZ seconds (default 100 Hz) to standard
output, or appended to --out FILE (flushed after every line, so a `checkup watch FILE` sees a
growing file with a partial last line at times). Prints to stderr the wall time of the last
line, for latency measurements. Standard library only.
"""
import argparse
import sys
import time


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run")
    ap.add_argument("--rate", type=float, default=100.0)
    ap.add_argument("--out")
    a = ap.parse_args()
    with open(a.run, "rb") as f:
        lines = f.read().splitlines(keepends=True)
    out = open(a.out, "ab", buffering=0) if a.out else sys.stdout.buffer
    out.write(lines[0])
    out.flush()
    t0 = time.monotonic()
    for i, line in enumerate(lines[1:]):
        delay = t0 + i / a.rate - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        out.write(line)
        out.flush()
    print(f"last line written at {time.time():.6f} ({len(lines) - 1} lines)", file=sys.stderr)


if __name__ == "__main__":
    main()
