"""Where the test suite's time goes: a pytest plugin that records, per test, the wall time and
JAX's own compile-pipeline durations (tracing, lowering, XLA compilation), and every XLA
compilation by program name; run as a script, it summarises the records.

Record (each xdist worker writes `<dir>/<worker>.json`)::

    PYTHONPATH=benchmarks SUITE_PROFILE_DIR=/tmp/prof JAXROD_CACHE_DIR=/tmp/fresh-cache \\
        pytest -q -n auto --dist loadgroup -p suite_profile

(a fresh cache directory, as CI has). Summarise::

    python benchmarks/suite_profile.py /tmp/prof

prints, per worker, the total wall time and how much of it was XLA compilation, tracing and
lowering, the files by time, the slowest tests, and the programs by total compile time
(name, count, seconds, per worker: a program compiled on both workers is a candidate for a
shared structure or a later place in the order). The last line is one JSON object of the
totals. It uses only `jax.monitoring`'s public duration events, so it measures what the
suite does, not a model of it.
"""

import collections
import json
import os
import sys
import time

EVENTS = {
    "/jax/core/compile/backend_compile_duration": "compile",
    "/jax/core/compile/jaxpr_trace_duration": "trace",
    "/jax/core/compile/jaxpr_to_mlir_module_duration": "lower",
}

_current = {"test": "<collection>"}
_tests = collections.defaultdict(lambda: collections.defaultdict(float))
_programs = []


def _listen(event, duration, **kwargs):
    kind = EVENTS.get(event)
    if kind is None:
        return
    record = _tests[_current["test"]]
    record[kind] += duration
    record[kind + "_count"] += 1
    if kind == "compile":
        _programs.append((_current["test"], kwargs.get("fun_name", "?"), round(duration, 3)))


def pytest_configure(config):
    from jax import monitoring

    monitoring.register_event_duration_secs_listener(_listen)


def pytest_runtest_protocol(item, nextitem):
    _current["test"] = item.nodeid
    _tests[item.nodeid]["start"] = time.time()


def pytest_runtest_logfinish(nodeid, location):
    record = _tests.get(nodeid)
    if record is not None and "start" in record:  # (the xdist controller runs no tests)
        record["wall"] = time.time() - record["start"]
    _current["test"] = "<between tests>"


def pytest_sessionfinish(session):
    if not any("wall" in t for t in _tests.values()):
        return  # the xdist controller: its workers write the records
    folder = os.environ.get("SUITE_PROFILE_DIR", "suite-profile")
    os.makedirs(folder, exist_ok=True)
    worker = os.environ.get("PYTEST_XDIST_WORKER", "main")
    with open(os.path.join(folder, f"{worker}.json"), "w") as f:
        json.dump({"tests": _tests, "programs": _programs}, f)


def summarise(folder, top=25):
    totals = {}
    programs = collections.defaultdict(lambda: collections.defaultdict(lambda: [0, 0.0]))
    for name in sorted(os.listdir(folder)):
        if not name.endswith(".json"):
            continue
        worker = name[:-5]
        with open(os.path.join(folder, name)) as f:
            data = json.load(f)
        tests = data["tests"]
        sums = {k: sum(t.get(k, 0.0) for t in tests.values())
                for k in ("wall", "compile", "trace", "lower")}
        totals[worker] = {k: round(v, 1) for k, v in sums.items()}
        print(f"{worker}: wall {sums['wall']:.0f} s; XLA compile {sums['compile']:.0f} s, "
              f"tracing {sums['trace']:.0f} s, lowering {sums['lower']:.0f} s")
        files = collections.defaultdict(lambda: collections.Counter())
        for nodeid, t in tests.items():
            files[nodeid.split("::")[0]].update({k: t.get(k, 0.0) for k in sums})
        for path, c in sorted(files.items(), key=lambda kv: -kv[1]["wall"])[:top]:
            print(f"  {c['wall']:7.1f} s  (compile {c['compile']:6.1f}, trace {c['trace']:5.1f}, "
                  f"lower {c['lower']:5.1f})  {path}")
        for _, program, seconds in data["programs"]:
            entry = programs[program][worker]
            entry[0] += 1
            entry[1] += seconds
    print("slowest programs (XLA compile seconds, count, per worker):")
    ranked = sorted(programs.items(), key=lambda kv: -sum(v[1] for v in kv[1].values()))
    for program, per in ranked[:top]:
        cells = "  ".join(f"{w} {n:4d} x {s:6.1f} s" for w, (n, s) in sorted(per.items()))
        print(f"  {sum(v[1] for v in per.values()):7.1f} s  {cells}  {program}")
    print(json.dumps({"workers": totals,
                      "compile_seconds": round(sum(t["compile"] for t in totals.values()), 1),
                      "wall_seconds": round(sum(t["wall"] for t in totals.values()), 1)}))


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit("usage: python benchmarks/suite_profile.py PROFILE_DIR")
    summarise(sys.argv[1])
