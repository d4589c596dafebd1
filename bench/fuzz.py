# SPDX-License-Identifier: GPL-3.0-or-later
"""A large random fuzz of the entry points (issue 13), beyond the fast hypothesis profile of
tests/nvector/test_fuzz.py: the problems of the samples and of the replay corpus, and their results, with one
to three values replaced by hostile ones, deleted or scaled, through solve_problem, fuse_results and
relative_motion_results.

Every call must give a finite result or raise CalibrationError; any other exception, any warning
(numpy's RuntimeWarning included) or a non-finite number in a result is a failure, printed with its seed.

    python bench/fuzz.py --cases 20000 --seed 1
"""

import argparse
import copy
import json
import math
import pathlib
import random
import sys
import time
import warnings

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from kanatani_addon.nvector import (  # noqa: E402
    CalibrationError,
    fuse_results,
    relative_motion_results,
    solve_problem,
)

HOSTILE = [
    None, True, False, "1.5", "false", "", 0, -1, 1, 0.5, 1e-300, -1e-300, 5e-324, 1e-50, 1e-9, 1e15,
    1.0000001e15, 1e300, -1e300, 1.7976931348623157e308, 10**400, -(10**400), 2**63, math.nan, math.inf,
    -math.inf, [], {}, [1, 2], [1, 2, 3, 4], [[1, 2]], [True, False], ["1", "2"], {"k1": 1}, [[[[[]]]]],
]  # fmt: skip


def _paths(x, prefix=()):
    out = [prefix]
    if isinstance(x, dict):
        for k, v in x.items():
            out.extend(_paths(v, (*prefix, k)))
    elif isinstance(x, list):
        for i, v in enumerate(x):
            out.extend(_paths(v, (*prefix, i)))
    return out


def _hostile(rng):
    kind = rng.random()
    if kind < 0.6:
        return copy.deepcopy(rng.choice(HOSTILE))
    if kind < 0.8:
        return rng.choice([-1.0, 1.0]) * 10.0 ** rng.uniform(-320, 308)
    return rng.randint(-(10**20), 10**20)


def mutate(rng, base):
    x = copy.deepcopy(base)
    for _ in range(rng.randint(1, 3)):
        path = rng.choice(_paths(x))
        if not path:
            continue
        parent = x
        try:
            for k in path[:-1]:
                parent = parent[k]
            target = parent[path[-1]]
        except (KeyError, IndexError, TypeError):
            continue
        action = rng.random()
        if action < 0.6:
            parent[path[-1]] = _hostile(rng)
        elif action < 0.75:
            del parent[path[-1]]
        elif action < 0.9 and isinstance(target, float):
            parent[path[-1]] = target * rng.choice([0.0, -1.0, 1e-12, 1e12, 1e200, 1.0 + 1e-15])
        elif isinstance(x, dict) and "lines" in x:
            x["lens_distortion"] = rng.choice(
                [
                    {"k1": rng.choice([_hostile(rng), rng.uniform(-1, 1)])},
                    {"estimate": ["k1"]},
                    {"estimate": rng.choice([["k1", "k2"], _hostile(rng)]), "k3": _hostile(rng)},
                ]
            )
    return x


def _finite(x):
    json.dumps(x, allow_nan=False)


def run(fn, *args):
    """'ok', 'error' or a failure description."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        try:
            _finite(fn(*args))
            return "ok"
        except CalibrationError:
            return "error"
        except Exception as err:  # noqa: BLE001 - a failure of the fuzz: report it
            return f"{type(err).__name__}: {err}"


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", type=int, default=5000)
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    problems = [json.loads(p.read_text()) for p in sorted((ROOT / "samples").glob("*/*.problem.json"))]
    # the replay corpus adds edge-point lines, three sets, estimated principal points and large problems
    corpus = json.loads((ROOT / "tests/nvector/replay/corpus.json").read_text())
    problems += [
        c["input"]
        for c in corpus
        if c["call"] == "solve" and isinstance(c.get("output"), dict) and len(str(c)) < 60000
    ]
    results = [solve_problem(copy.deepcopy(p)) for p in problems]
    counts = {"ok": 0, "error": 0}
    failures = 0
    start = time.perf_counter()
    for case in range(args.cases):
        rng = random.Random(args.seed * 1_000_003 + case)
        which = rng.random()
        if which < 0.7:
            call = ("solve", solve_problem, mutate(rng, rng.choice(problems)))
        elif which < 0.85:
            call = (
                "fuse",
                fuse_results,
                [mutate(rng, rng.choice(results)) for _ in range(rng.randint(1, 3))],
            )
        else:
            call = ("motion", relative_motion_results, mutate(rng, rng.choice(results)), rng.choice(results))
        outcome = run(call[1], *call[2:])
        if outcome in counts:
            counts[outcome] += 1
        else:
            failures += 1
            print(f"case {case} ({call[0]}): {outcome[:300]}")
    elapsed = time.perf_counter() - start
    print(f"{args.cases} cases, seed {args.seed}: {counts['ok']} results, {counts['error']} sentences, "
          f"{failures} failures, {elapsed:.1f} s")  # fmt: skip
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
