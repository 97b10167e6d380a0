"""Where a test suite compiles (issue 19): a pytest plugin that logs each of JAX's
compilations with the test that made it, and a summary of the logs.

    rm -rf /tmp/compile_log && JAXGRAN_CACHE_DIR=$(mktemp -d) JAX_LOG_COMPILES=1 \\
      COMPILE_LOG_DIR=/tmp/compile_log PYTHONPATH=benchmarks \\
      python -m pytest -q -p no:cacheprovider -p compile_log
    python benchmarks/compile_log.py /tmp/compile_log

One log per process (each xdist worker; tests that start processes of their own are not
counted). The summary: XLA's compile time of the programs not found in the persistent cache,
by program and by test, with lowering and tracing. Figures in benchmarks/RESULTS.md
("Where a cold test suite compiles").
"""

from __future__ import annotations

import collections
import logging
import os
import re
import sys
from pathlib import Path

_CURRENT = {"test": "-"}


class _WithTest(logging.Filter):
    def filter(self, record):
        record.test = _CURRENT["test"]
        return True


def pytest_configure(config):
    folder = Path(os.environ.get("COMPILE_LOG_DIR", "compile_log"))
    folder.mkdir(parents=True, exist_ok=True)
    worker = os.environ.get("PYTEST_XDIST_WORKER", "main")
    handler = logging.FileHandler(folder / f"{worker}.log")
    handler.addFilter(_WithTest())
    handler.setFormatter(logging.Formatter("%(created).3f\t%(test)s\t%(message)s"))
    handler.setLevel(logging.WARNING)
    logger = logging.getLogger("jax")
    logger.addHandler(handler)
    logger.setLevel(logging.WARNING)


def pytest_runtest_setup(item):
    _CURRENT["test"] = item.nodeid


def summarize(folder: Path, top: int = 25) -> None:
    compiled, count, hits = (collections.Counter() for _ in range(3))
    by_test, lowering, tracing = (collections.Counter() for _ in range(3))
    for log in sorted(folder.glob("*.log")):
        after_hit = False
        for line in log.read_text(errors="replace").splitlines():
            parts = line.split("\t", 2)
            if len(parts) < 3:
                continue
            _, test, message = parts
            found = re.match(r"Finished XLA compilation of (\S+) in ([0-9.e-]+) sec", message)
            if found:
                name, seconds = found.group(1), float(found.group(2))
                if after_hit:  # loaded from the persistent cache, not compiled
                    hits[name] += 1
                else:
                    compiled[name] += seconds
                    count[name] += 1
                    by_test[test] += seconds
                after_hit = False
                continue
            after_hit = message.startswith("Persistent compilation cache hit")
            found = re.match(r"Finished jaxpr to MLIR module conversion \S+ in ([0-9.e-]+)",
                             message)
            if found:
                lowering[test] += float(found.group(1))
                continue
            found = re.match(r"Finished tracing .* in ([0-9.e-]+) sec", message)
            if found:
                tracing[test] += float(found.group(1))
    print(f"XLA compilation {sum(compiled.values()):.0f} s, lowering "
          f"{sum(lowering.values()):.0f} s, tracing {sum(tracing.values()):.0f} s")
    print("\nprograms: seconds, compilations, cache hits")
    for name, seconds in compiled.most_common(top):
        print(f"{seconds:8.1f} {count[name]:5d} {hits[name]:5d}  {name}")
    print("\ntests: compilation, lowering, tracing seconds")
    for test, seconds in by_test.most_common(top):
        print(f"{seconds:8.1f} {lowering[test]:6.1f} {tracing[test]:6.1f}  {test}")


if __name__ == "__main__":
    summarize(Path(sys.argv[1] if len(sys.argv) > 1 else "compile_log"))
