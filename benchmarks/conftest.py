"""pytest-benchmark suites of reefcensus (``make bench``; issue 30 step 5, issue 32).

Each paired benchmark is one test parametrised over ``side``: ``baseline`` (a well-known
tool doing the same work: ``pandas.read_csv``, Embree's first hit, the bare forward pass,
DBSCAN) and ``reefcensus``, both timed by pytest-benchmark in the same run and grouped by
the benchmark's name; :func:`pytest_benchmark_update_json` adds, per group, the ratio of
the two minima (wall and CPU) to the JSON.  Benchmarks of memory run a child process that
reads its own ``VmHWM`` (:func:`synthetic.child_peak`).  The machine's load average is
recorded beside every figure: on a shared machine report ratios, not absolute times.

Run: ``python -m pytest benchmarks -o python_files='bench_*.py'
--benchmark-json=bench-results/benchmarks.json`` (``make bench``).
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable

import pytest

SIDES = ("baseline", "reefcensus")


@pytest.fixture
def timed(benchmark):
    """``timed(fn, rounds=3, warmup=1)``: ``fn`` timed by pytest-benchmark (wall), with its
    CPU time per round and the load average recorded in ``extra_info``; returns fn()."""

    def run(fn: Callable[[], object], *, rounds: int = 3, warmup: int = 1, **info) -> object:
        cpu: list[float] = []

        def one() -> object:
            c0 = time.process_time()
            out = fn()
            cpu.append(time.process_time() - c0)
            return out

        load = os.getloadavg()
        result = benchmark.pedantic(one, rounds=rounds, iterations=1, warmup_rounds=warmup)
        measured = cpu[warmup:] or cpu
        benchmark.extra_info.update(
            cpu_s_min=min(measured),
            cpu_count=os.cpu_count(),
            load_average_1min=round(load[0], 2),
            **info,
        )
        return result

    return run


def _ratios(benchmarks: list[dict]) -> dict:
    by_group: dict[str, dict[str, dict]] = {}
    for b in benchmarks:
        side = b.get("extra_info", {}).get("side")
        if side in SIDES and b.get("group"):
            by_group.setdefault(b["group"], {})[side] = b
    out = {}
    for group, sides in sorted(by_group.items()):
        if set(sides) != set(SIDES):
            continue
        base, ours = sides["baseline"], sides["reefcensus"]
        out[group] = {
            "baseline": base["extra_info"].get("what", base["name"]),
            "baseline_s": base["stats"]["min"],
            "reefcensus_s": ours["stats"]["min"],
            "wall_ratio": ours["stats"]["min"] / base["stats"]["min"],
            "baseline_cpu_s": base["extra_info"]["cpu_s_min"],
            "reefcensus_cpu_s": ours["extra_info"]["cpu_s_min"],
            "cpu_ratio": ours["extra_info"]["cpu_s_min"] / base["extra_info"]["cpu_s_min"],
            "load_average_1min": [
                base["extra_info"]["load_average_1min"],
                ours["extra_info"]["load_average_1min"],
            ],
        }
    return out


def pytest_benchmark_update_json(config, benchmarks, output_json):
    """The ratio of each paired benchmark (reefcensus / baseline, same run) in the JSON."""
    output_json["ratios"] = _ratios(output_json["benchmarks"])


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    session = getattr(config, "_benchmarksession", None)
    if session is None or not session.benchmarks:
        return
    rows = [b.as_dict(include_data=False) for b in session.benchmarks]
    ratios = _ratios(rows)
    if not ratios:
        return
    tr = terminalreporter
    tr.write_sep("-", "reefcensus / baseline, same run (min of the rounds)")
    for group, r in ratios.items():
        tr.write_line(
            f"{group:32s} wall {r['wall_ratio']:6.2f}x   CPU {r['cpu_ratio']:6.2f}x   "
            f"(baseline {r['baseline_s']:.3f} s; load {r['load_average_1min'][0]})"
        )
