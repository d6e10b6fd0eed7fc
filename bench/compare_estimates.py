"""Whether two runs gave the same estimates: record by record, every field but `timings_ms`
(docs/formats.md), of two JSON Lines files, or of every `*.jsonl` file two folders share
(a suite's work folders). Exit code 0 when they are the same, 1 when not.

    python bench/compare_estimates.py before.jsonl after.jsonl
    python bench/compare_estimates.py /tmp/suite-before /tmp/suite-after
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any


def records(path: Path) -> list[dict[str, Any]]:
    out = []
    with path.open() as f:
        for line in f:
            if line.strip():
                rec = json.loads(line)
                rec.pop("timings_ms", None)  # how long it took: the only field that may differ
                out.append(rec)
    return out


def compare(a: Path, b: Path) -> tuple[int, int]:
    """(records, records that differ, a missing record counting as one)."""
    ra, rb = records(a), records(b)
    differ = sum(x != y for x, y in zip(ra, rb, strict=False)) + abs(len(ra) - len(rb))
    return max(len(ra), len(rb)), differ


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("before", type=Path)
    ap.add_argument("after", type=Path)
    args = ap.parse_args()
    if args.before.is_dir():
        names = sorted(p.relative_to(args.before) for p in args.before.rglob("*.jsonl"))
        pairs = [(args.before / n, args.after / n) for n in names if (args.after / n).is_file()]
        missing = [str(n) for n in names if not (args.after / n).is_file()]
        if missing:
            print(f"{len(missing)} files only in {args.before}, e.g. {missing[0]}")
    else:
        pairs, missing = [(args.before, args.after)], []
    total = differing_files = 0
    for a, b in pairs:
        n, d = compare(a, b)
        total += n
        if d:
            differing_files += 1
            print(f"{a.name}: {d} of {n} records differ")
    print(f"{len(pairs)} files, {total} records: {differing_files} files differ")
    sys.exit(1 if differing_files or missing else 0)


if __name__ == "__main__":
    main()
