"""Write tests/slow_tests.txt, the tests `make test-fast` leaves out, from measured durations.

`make test-fast` is the inner loop: every test but the slow files of tests/conftest.py
(SLOW_FILES) and the tests listed in tests/slow_tests.txt, those that took ``--threshold``
seconds or more (set-up included: a module's expensive fixture counts for the test that
builds it) in a measured run.  The list is data, measured on this project's machine; a new
test runs in test-fast until the list is made again:

    make test-durations     # the whole suite with --durations=0, then this tool, then
                            # test-fast measured and merged (a fixture whose first user
                            # left the fast set moves to the next one)

or by hand:

    pytest -n 2 --dist loadfile --durations=0 -q > /tmp/durations.txt
    python tools/slow_tests.py /tmp/durations.txt [--merge] [--threshold 0.1]

Nothing here times a test for a verdict: the durations only choose the inner loop's tests.
"""

from __future__ import annotations

import argparse
import re
import sys
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LIST = ROOT / "tests" / "slow_tests.txt"
_LINE = re.compile(r"\s*([0-9.]+)s (call|setup|teardown)\s+(\S.*?)\s*$")
HEADER = """\
# The tests `make test-fast` leaves out besides tests/conftest.py's SLOW_FILES: each took
# {threshold:g} s or more (set-up included) in a measured run of the suite.  Made by
# tools/slow_tests.py (`make test-durations` makes it again); one pytest node id a line.
"""


def durations(text: str) -> Counter[str]:
    """Seconds per node id (call, set-up and tear-down summed) of a ``--durations`` report."""
    out: Counter[str] = Counter()
    for line in text.splitlines():
        m = _LINE.match(line)
        if m:
            out[m.group(3)] += float(m.group(1))
    return out


def read_list(path: Path = LIST) -> set[str]:
    """The node ids of an existing list (comments and blank lines skipped)."""
    if not path.is_file():
        return set()
    return {s for line in path.read_text("utf-8").splitlines()
            if (s := line.strip()) and not s.startswith("#")}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("report", help="pytest --durations=0 output ('-': standard input)")
    ap.add_argument("--threshold", type=float, default=0.1, help="seconds (default 0.1)")
    ap.add_argument("--merge", action="store_true",
                    help="keep the ids already listed (for a test-fast run's report)")
    args = ap.parse_args(argv)
    text = sys.stdin.read() if args.report == "-" else Path(args.report).read_text("utf-8")
    measured = durations(text)
    if not measured:
        print(f"{args.report}: no durations found (run pytest with --durations=0)",
              file=sys.stderr)
        return 2
    slow = {t for t, s in measured.items() if s >= args.threshold}
    if args.merge:
        slow |= read_list()
    LIST.write_text(HEADER.format(threshold=args.threshold)
                    + "".join(f"{t}\n" for t in sorted(slow)), "utf-8")
    print(f"{LIST.relative_to(ROOT)}: {len(slow)} tests of {args.threshold:g} s or more"
          f" ({sum(measured[t] for t in slow if t in measured):.0f} s of"
          f" {sum(measured.values()):.0f} s measured)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
