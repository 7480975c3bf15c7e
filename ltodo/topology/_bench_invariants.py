"""Timing of ``identify`` and ``is_knotted`` on messy diagrams (not a test; ``ltodo bench knots`` later).

Run ``python -m ltodo.topology._bench_invariants [--count N] [--seed S]``. It builds four families of
closed diagrams whose crossings a real cable could produce, times each call on each diagram, and
prints p50 / max per crossing-count bucket (raw crossings as detected, and crossings left after
Reidemeister I/II/nugatory simplification, which is what the cost depends on):

* ``walk``: random 3-D walks (a dropped cable) closed above;
* ``messy``: 3_1, 4_1, 5_1 and 3_1#4_1 curves with random kinks and fingers, seen from a random
  direction (knot type known);
* ``unknot``: curves with one height maximum seen from a random direction (unknots that R1/R2
  often cannot undo) and ``T(1, q)`` torus curves;
* ``torus``: torus knots ``T(p, q)`` with up to 31 crossings (nothing simplifies them).

The verdicts of the ``messy`` and ``unknot`` families are checked against the construction; a
mismatch is printed and makes the exit status 1.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np

from ltodo.topology.curves import (
    add_fingers,
    add_kinks,
    bridge_unknot,
    connected_sum,
    figure_eight,
    random_rotation,
    random_walk,
    rotate,
    torus_knot,
)
from ltodo.topology.diagram import Diagram, close_above, crossings_from_polyline
from ltodo.topology.invariants import identify, is_knotted, reduced_code


@dataclass
class Sample:
    family: str
    raw: int
    reduced: int
    t_diagram: float
    t_identify: float
    t_knotted: float
    name: str
    expected: str | None


def _timed(fn: Callable[[], object]) -> tuple[object, float]:
    t = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t


def _families(
    rng: np.random.Generator, count: int
) -> Iterator[tuple[str, Callable[[], Diagram], str | None]]:
    for _ in range(count):
        walk = random_walk(rng, int(rng.integers(100, 900)), n=1500)
        yield "walk", lambda w=walk: close_above(w), None
    bases = {
        "3_1": torus_knot(2, 3),
        "4_1": figure_eight(),
        "5_1": torus_knot(2, 5),
        "3_1#4_1": connected_sum(torus_knot(2, 3), figure_eight()),
    }
    names = list(bases)
    for i in range(count):
        name = names[i % len(names)]
        curve = add_kinks(bases[name], int(rng.integers(2, 8)), rng, size=0.08)
        curve = add_fingers(curve, int(rng.integers(2, 6)), rng, reach=1.2)
        curve = rotate(curve, random_rotation(rng))
        yield "messy", lambda c=curve: crossings_from_polyline(c, closed=True), name
    for i in range(count):
        if i % 4 == 3:
            q = int(rng.integers(5, 10))
            t = np.linspace(0, 2 * np.pi, 1500, endpoint=False)
            curve = np.stack(
                [(2 + np.cos(q * t)) * np.cos(t), (2 + np.cos(q * t)) * np.sin(t), np.sin(q * t)], 1
            )
        else:
            curve = bridge_unknot(rng, wiggles=int(rng.integers(8, 16)), n=2000)
        curve = rotate(curve, random_rotation(rng))
        yield "unknot", lambda c=curve: crossings_from_polyline(c, closed=True), "0_1"
    for p, q in [
        (3, 4),
        (3, 5),
        (3, 7),
        (4, 5),
        (3, 8),
        (5, 6),
        (4, 7),
        (3, 11),
        (4, 9),
        (5, 7),
        (2, 29),
        (2, 31),
    ]:
        yield "torus", lambda p=p, q=q: crossings_from_polyline(torus_knot(p, q, n=3000), closed=True), None


def run(count: int, seed: int) -> list[Sample]:
    rng = np.random.default_rng(seed)
    identify(close_above(torus_knot(2, 3)[:-40]))  # warm up imports and caches
    out = []
    for family, make, expected in _families(rng, count):
        diagram, t_d = _timed(make)
        knot, t_i = _timed(lambda d=diagram: identify(d))
        _, t_k = _timed(lambda d=diagram: is_knotted(d))
        out.append(
            Sample(family, diagram.n_crossings, reduced_code(diagram).n, t_d, t_i, t_k, knot.label, expected)
        )
    return out


def _bucket(n: int) -> str:
    if n >= 40:
        return "40+"
    lo = 10 * (n // 10)
    return f"{lo}-{lo + 9}"


def _table(samples: list[Sample], key: Callable[[Sample], int], title: str) -> str:
    groups: dict[str, list[Sample]] = {}
    for s in samples:
        groups.setdefault(_bucket(key(s)), []).append(s)
    lines = [
        title,
        f"{'crossings':>10} {'count':>6} {'identify p50':>13} {'max':>8} {'is_knotted p50':>15} {'max':>8}"
        f" {'both max':>9} {'diagram max':>12}",
    ]
    for b in sorted(groups, key=lambda s: int(s.split("-")[0].rstrip("+"))):
        g = groups[b]
        ti = [s.t_identify * 1e3 for s in g]
        tk = [s.t_knotted * 1e3 for s in g]
        both = [(s.t_identify + s.t_knotted) * 1e3 for s in g]
        td = [s.t_diagram * 1e3 for s in g]
        lines.append(
            f"{b:>10} {len(g):>6} {statistics.median(ti):>11.2f}ms {max(ti):>6.2f}ms"
            f" {statistics.median(tk):>13.2f}ms {max(tk):>6.2f}ms {max(both):>7.2f}ms {max(td):>10.2f}ms"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=60, help="diagrams per random family (default 60)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    samples = run(args.count, args.seed)
    print(_table(samples, lambda s: s.reduced, "by crossings after simplification"))
    print()
    print(_table(samples, lambda s: s.raw, "by raw crossings (as detected)"))
    print()
    for family in ("walk", "messy", "unknot", "torus"):
        fam = [s for s in samples if s.family == family]
        names: dict[str, int] = {}
        for s in fam:
            names[s.name] = names.get(s.name, 0) + 1
        print(
            f"{family:>7}: {len(fam)} diagrams, raw crossings up to {max(s.raw for s in fam)}, names {names}"
        )
    wrong = [s for s in samples if s.expected is not None and s.name != s.expected]
    for s in wrong:
        print(f"MISMATCH {s.family}: expected {s.expected}, got {s.name} ({s.raw} crossings)")
    worst = max(s.t_identify + s.t_knotted for s in samples if s.reduced <= 30)
    print(f"worst identify + is_knotted up to 30 crossings after simplification: {worst * 1e3:.1f} ms")
    return 1 if wrong else 0


if __name__ == "__main__":
    raise SystemExit(main())
