"""`make mutation`'s summary: mutmut's per-mutant results as killed / total per file.

Reads `mutmut results --all true` (run from the repository root after `mutmut run`), groups the
mutants by source file and prints one row per file and a total. The score is killed / total, where
total counts every mutant mutmut made (survivors, timeouts and mutants no test reaches included);
timeouts are shown in their own column and are not counted as killed. Exits 1 when the total score
is below --min (percent).
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
from collections import Counter, defaultdict

LINE = re.compile(r"^\s*(?P<name>[\w.ǁ]+?)__mutmut_\d+: (?P<status>.+?)\s*$")
COLUMNS = ("killed", "timeout", "survived", "no tests")


def parse(text: str) -> dict[str, Counter]:
    """{module path: Counter of statuses} from the text of `mutmut results --all true`."""
    by_file: dict[str, Counter] = defaultdict(Counter)
    for line in text.splitlines():
        match = LINE.match(line)
        if not match:
            continue
        # synteleop.filters.xǁOneEuroFilterǁ__call__ or synteleop.filters.x__alpha: the module is
        # everything before the last dotted part that starts with "x".
        module = match["name"].rsplit(".x", 1)[0]
        by_file[module.replace(".", "/") + ".py"][match["status"]] += 1
    return dict(by_file)


def table(by_file: dict[str, Counter]) -> tuple[str, float]:
    rows = [
        f"{'file':32} {'killed':>7} {'timeout':>8} {'survived':>9} {'no tests':>9} {'other':>6} {'total':>6}  score"
    ]
    total: Counter = Counter()
    for path in sorted(by_file):
        counts = by_file[path]
        total.update(counts)
        rows.append(_row(path, counts))
    rows.append(_row("total", total))
    n = sum(total.values())
    return "\n".join(rows), (100.0 * total["killed"] / n if n else 0.0)


def _row(label: str, counts: Counter) -> str:
    n = sum(counts.values())
    other = n - sum(counts[c] for c in COLUMNS)
    score = f"{100.0 * counts['killed'] / n:5.1f} % ({counts['killed']}/{n})" if n else "-"
    cells = " ".join(f"{counts[c]:>{w}}" for c, w in zip(COLUMNS, (7, 8, 9, 9), strict=True))
    return f"{label:32} {cells} {other:>6} {n:>6}  {score}"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mutmut", default="mutmut", help="the mutmut command")
    parser.add_argument("--min", type=float, default=0.0, help="fail below this total score [%%]")
    args = parser.parse_args(argv)
    text = subprocess.run([args.mutmut, "results", "--all", "true"], capture_output=True, text=True, check=True).stdout
    by_file = parse(text)
    if not by_file:
        print("no mutmut results found: run `mutmut run` first", file=sys.stderr)
        return 2
    report, score = table(by_file)
    print(report)
    if score < args.min:
        print(f"mutation score {score:.1f} % is below the required {args.min:g} %", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
