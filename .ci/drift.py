"""Print the packages of a `pip freeze` (stdin) whose version differs from a lock file (argv[1])."""

import sys


def pins(lines):
    out = {}
    for line in lines:
        line = line.split("#", 1)[0].strip()
        if "==" in line:
            name, version = line.split("==", 1)
            out[name.strip().lower().replace("_", "-")] = version.strip()
    return out


locked = pins(open(sys.argv[1]))
now = pins(sys.stdin)
rows = [f"  {n}: {locked.get(n, '(not locked)')} -> {now.get(n, '(gone)')}"
        for n in sorted(set(locked) | set(now)) if locked.get(n) != now.get(n)]
print("\n".join(rows) if rows else "  none")
