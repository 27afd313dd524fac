"""The tail every study in `inverse/` shares: its command line, its report and its figure.

A study module defines `main(argv=None)` (run by `python -m inverse.<study>` and by
`jaxrod fit <study>`) that parses its arguments with [`parse`][], computes a report dict,
draws its figure and ends with [`save_figure`][] and [`finish`][]:

- `--out DIR` (default `inverse_out`), `--quick` and `--json`, plus the study's own options;
- `DIR/<study>.json`: the report (indented), and `DIR/<study>.png`: the figure;
- stdout: the report as one JSON line with `--json`, else the study's human-readable summary.
"""

import argparse
import json
import os


def parse(doc, argv=None, *, quick_help, extra=()):
    """Parse `argv` with the common options (description: the first line of `doc`) and the
    study's own, `extra`: `(flag, add_argument keywords)` pairs. Creates `--out`."""
    p = argparse.ArgumentParser(description=doc.splitlines()[0])
    p.add_argument("--out", default="inverse_out", help="output directory")
    p.add_argument("--quick", action="store_true", help=quick_help)
    p.add_argument("--json", action="store_true", help="print the JSON report to stdout")
    for flag, kwargs in extra:
        p.add_argument(flag, **kwargs)
    ns = p.parse_args(argv)
    os.makedirs(ns.out, exist_ok=True)
    return ns


def save_figure(fig, out, name):
    """Lay out `fig`, write it to `out/<name>.png` and close it."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    fig.savefig(os.path.join(out, f"{name}.png"), dpi=120)
    plt.close(fig)


def finish(ns, name, report, summary):
    """Write `report` to `ns.out/<name>.json`; print it as one JSON line with `--json`, else
    call `summary()` (which prints the study's summary). Returns `report`."""
    with open(os.path.join(ns.out, f"{name}.json"), "w") as f:
        json.dump(report, f, indent=2)
    if ns.json:
        print(json.dumps(report))
    else:
        summary()
    return report
