"""Instructions per function from tbcount's block counts and the ELF's symbols.

    python3 by_function.py ELF TB_FILE [INSTRUCTIONS_PER_STEP] [ROWS]

Prints each function's share of all executed instructions; with INSTRUCTIONS_PER_STEP (the
report's steady-state step), also that share scaled to one step (shares of the whole run:
warm-up, steps, boot and the serial server's waiting, so a per-step figure is approximate).
"""
import bisect
import collections
import subprocess
import sys

elf, blocks = sys.argv[1], sys.argv[2]
per_step = float(sys.argv[3]) if len(sys.argv) > 3 else None
rows = int(sys.argv[4]) if len(sys.argv) > 4 else 30

symbols = []
nm = subprocess.run(["arm-none-eabi-nm", "-S", "-C", elf], capture_output=True, text=True, check=True)
for line in nm.stdout.splitlines():
    parts = line.split(None, 3)
    if len(parts) == 4 and parts[2] in "tT":
        symbols.append((int(parts[0], 16) & ~1, int(parts[1], 16), parts[3]))
symbols.sort()
starts = [s[0] for s in symbols]

by_function = collections.Counter()
total = 0
for line in open(blocks):
    pc, n, count = line.split()
    pc, executed = int(pc, 16) & ~1, int(n) * int(count)
    total += executed
    i = bisect.bisect_right(starts, pc) - 1
    inside = i >= 0 and pc < symbols[i][0] + symbols[i][1]
    by_function[symbols[i][2] if inside else hex(pc)] += executed

print(f"{total} instructions executed")
for name, executed in by_function.most_common(rows):
    share = executed / total
    scaled = f"{share * per_step:10.0f}  " if per_step else ""
    print(f"{100 * share:5.1f} %  {scaled}{name[:140]}")
