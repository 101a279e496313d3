#!/usr/bin/env python3
"""Exact instructions between marker calls, by function, from a QEMU exec log.

usage: insn_breakdown.py ELF LOG

LOG is what `qemu-system-arm -accel tcg,one-insn-per-tb=on -d exec,nochain -D LOG`
writes (a FIFO works: the log is read as a stream). The firmware calls
`mark_<2k-1>()` just before and `mark_<2k>()` just after the code of interest;
every instruction executed from one marker's entry to the next is attributed to
the function whose address range holds it (symbols from `arm-none-eabi-nm`),
and the markers' own instructions are left out.

Code the optimiser inlined into `CompassPipeline::step` has no symbol of its
own; for it a second table attributes each instruction, from the debug line
information (`arm-none-eabi-addr2line -i`), to the function that `step`'s code
was inlined from, two levels deep (`BREAKDOWN_DEPTH` in the environment changes it).
"""
import bisect
import collections
import os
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
            marks[a] = int(p[3][5:])
fns.sort()
starts = [f[0] for f in fns]


def name(pc):
    i = bisect.bisect_right(starts, pc) - 1
    return fns[i][2] if i >= 0 and pc < fns[i][1] else "?"


def short(n):
    # Drop the crate path, generics and hashes so a row fits a line.
    for _ in range(3):
        n = re.sub(r"<[^<>]*>", "", n)
    n = re.sub(r"::h[0-9a-f]{16}$", "", n)
    return n.replace("multirotor_compass::", "").replace("compass_cortex_m_bench::", "bench::")


def inlined(pcs):
    """Per PC, the frames (innermost first) its instruction was inlined from."""
    out = subprocess.run(["arm-none-eabi-addr2line", "-e", elf, "-a", "-f", "-i", "-C"],
                         input="".join(f"{pc:#x}\n" for pc in pcs),
                         capture_output=True, text=True, check=True).stdout.splitlines()
    frames, pc, i = {}, None, 0
    while i < len(out):
        if out[i].startswith("0x"):
            pc = int(out[i], 16)
            frames[pc] = []
            i += 1
            continue
        frames[pc].append(out[i])
        i += 2  # function name, then file:line
    return frames


DEPTH = int(os.environ.get("BREAKDOWN_DEPTH", "2"))


def stage(chain):
    # The frames below CompassPipeline::step, outermost first, DEPTH levels deep.
    names = [short(f) for f in chain]
    for k, n in enumerate(names):
        if n.endswith("pipeline::CompassPipeline::step"):
            below = names[:k][::-1][:DEPTH]
            return " / ".join(below) if below else "(step itself)"
    return None


def report(a, b, hist):
    total = sum(hist.values())
    print(f"mark_{a} -> mark_{b}: {total} instructions")
    by_fn = collections.Counter()
    for pc, n in hist.items():
        by_fn[name(pc)] += n
    for fn, n in by_fn.most_common():
        if not re.fullmatch(r"mark_\d+", fn):
            print(f"    {n:6d}  {short(fn)}")
    frames = inlined(sorted(hist))
    by_stage = collections.Counter()
    for pc, n in hist.items():
        s = stage(frames.get(pc, []))
        if s is not None:
            by_stage[s] += n
    if by_stage:
        print("  of which inlined into CompassPipeline::step, by origin:")
        for s, n in by_stage.most_common():
            print(f"    {n:6d}  {s}")


cur, hist = None, collections.Counter()
with open(log) as f:
    for line in f:
        if not line.startswith("Trace"):
            continue
        try:
            pc = int(line.split("/", 2)[1], 16)
        except (IndexError, ValueError):
            continue
        k = marks.get(pc)
        if k is not None:
            # Only the bracketed spans: mark_(2k-1) -> mark_(2k).
            if cur is not None and cur % 2 == 1 and k == cur + 1 and hist:
                report(cur, k, hist)
            cur, hist = k, collections.Counter()
        elif cur is not None and cur % 2 == 1:
            hist[pc] += 1
