"""Coverage of ``ehss identify``'s 95 % intervals over hidden plants (docs/own-actuator.md).

Each seed draws a hidden plant (every uncertain parameter +-30 % about the default,
friction, a constant load and flow, a servo valve of 40-250 Hz with zeta 0.5-1.0), runs
``ehss excite``'s default experiment on it in process (the rig's noisy, quantised y and
p_L sensors, noise seed = the seed, 4 s), fits it knowing A and p_s, and counts the
fitted parameters whose 95 % interval holds the hidden value::

    PYTHONPATH=. python3 tools/identify_coverage.py --seeds 0-19 --workers 2

(``--json FILE`` keeps the per-seed results; ``--merge A.json B.json`` prints the table of
stored results, e.g. of runs over disjoint seeds.)
"""

from __future__ import annotations

import argparse
import json
from concurrent.futures import ProcessPoolExecutor

from scipy.stats import binomtest

from ehss_fmu.study.excite import hidden_case
from ehss_fmu.study.identify import identify
from ehss_fmu.study.tuning import parse_seeds


def one(seed: int) -> dict:
    truth, log, known = hidden_case(seed)
    fit = identify(log, known)
    out = {"seed": seed, "seconds": fit.seconds, "tau": fit.tau, "pairs": fit.pairs()}
    for n in fit.names:
        lo, hi = fit.interval(n)
        out[n] = {"true": truth[n], "estimate": fit.estimate[n], "lo": lo, "hi": hi,
                  "inside": bool(lo <= truth[n] <= hi)}  # fmt: skip
    return out


def table(rows: list[dict]) -> None:
    """Print the coverage per parameter and over all."""
    names = [k for k in rows[0] if isinstance(rows[0][k], dict)]
    print(f"{'parameter':12s} inside/seeds  median |error|/half-width")
    total = inside = 0
    for n in names:
        k = sum(r[n]["inside"] for r in rows)
        ratio = sorted(abs(r[n]["estimate"] - r[n]["true"]) / ((r[n]["hi"] - r[n]["lo"]) / 2)
                       for r in rows)  # fmt: skip
        print(f"{n:12s} {k:3d}/{len(rows):<3d}      {ratio[len(ratio) // 2]:.2f}")
        total += len(rows)
        inside += k
    median = sorted(r["seconds"] for r in rows)[len(rows) // 2]
    ci = binomtest(inside, total, 0.95).proportion_ci()  # Clopper-Pearson
    print(f"all: {inside}/{total} = {inside / total:.1%} inside their 95 % interval "
          f"(the coverage's own 95 % range {ci.low:.1%}-{ci.high:.1%}); "
          f"fit time median {median:.0f} s")  # fmt: skip
    bad = [r["seed"] for r in rows if r["tau"] > 10]
    print(f"seeds {[r['seed'] for r in rows]}; fits with a structured residual (tau > 10): {bad}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", default="0-9")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json", default=None, help="write the per-seed results here")
    ap.add_argument("--merge", nargs="+", default=None, help="print the table of these files")
    args = ap.parse_args()
    if args.merge:
        rows = [r for path in args.merge for r in json.load(open(path))]
        table(sorted(rows, key=lambda r: r["seed"]))
        return
    with ProcessPoolExecutor(args.workers) as pool:
        rows = list(pool.map(one, parse_seeds(args.seeds)))
    table(rows)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh, indent=1)


if __name__ == "__main__":
    main()
