#!/usr/bin/env python3
"""Exact instructions between marker calls, by function, from a QEMU exec log.

usage: insn_breakdown.py ELF LOG

LOG is what `qemu-system-arm -accel tcg,one-insn-per-tb=on -d exec,nochain -D LOG`
writes (a FIFO works: the log is read as a stream). The firmware calls
`mark_<k>()` just before and `mark_<k+1>()` just after the code of interest;
every instruction executed from one marker's entry to the next is attributed to
the function whose address range holds it (symbols from `arm-none-eabi-nm`),
and the markers' own instructions are left out.
"""
import bisect
import collections
import re
import subprocess
import sys

elf, log = sys.argv[1:3]
fns, marks = [], {}
nm = subprocess.run(["arm-none-eabi-nm", "-S", "-C", "--defined-only", elf],
                    capture_output=True, text=True, check=True).stdout
for line in nm.splitlines():
    p = line.split(None, 3)
    if len(p) == 4 and p[2] in "tTwW":
        a = int(p[0], 16) & ~1
        fns.append((a, a + int(p[1], 16), p[3]))
        if re.fullmatch(r"mark_\d+", p[3]):
            marks[a] = p[3]
fns.sort()
starts = [f[0] for f in fns]


def name(pc):
    i = bisect.bisect_right(starts, pc) - 1
    return fns[i][2] if i >= 0 and pc < fns[i][1] else "?"


def short(n):
    # Drop the crate path and generic noise so a row fits a line.
    n = re.sub(r"<[^<>]*>", "", re.sub(r"<[^<>]*>", "", n))
    n = re.sub(r"::h[0-9a-f]{16}$", "", n)
    return n.replace("multirotor_compass::", "")


cur, hist = None, collections.Counter()
rx = re.compile(r"^Trace \d+: \S+ \[[0-9a-f]+/([0-9a-f]+)/")
with open(log) as f:
    for line in f:
        m = rx.match(line)
        if not m:
            continue
        pc = int(m.group(1), 16)
        if pc in marks:
            if cur and hist:
                total = sum(hist.values())
                print(f"{cur} -> {marks[pc]}: {total} instructions")
                for fn, n in hist.most_common():
                    print(f"    {n:6d}  {short(fn)}")
            cur, hist = marks[pc], collections.Counter()
            continue
        n = name(pc)
        if cur and not re.fullmatch(r"mark_\d+", n):
            hist[n] += 1
