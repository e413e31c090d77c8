"""Obstacles and clearance: DP, DP + polish and local optimisation on a problem with an obstacle.

    python scripts/showcase_clearance.py [PROBLEM] [--starts 6] [--seed 0] [--figure docs/pillar.png]

Default problem: ``planar3_pillar`` (the paper's arm passing a pillar;
``planar3_post``: the paper's problem with a post beside link 1). One
Markdown row per method, all on the same discretised problem (the
``default`` preset's samples and constraints, one evaluator): the DP on
the problem without its obstacles, the DP, DP + polish, the local optimiser
(the same polish) from the held start and the best of the held start and
``--starts`` seeded random starts (:func:`jdt_pin.analysis.local.local_optimum`):
objective, peak P [N²m²], the smallest clearance minus margin at the samples
and on a 10× finer time grid along the continuous motion [mm], wall time [s]
and, for the multi-start row, how many starts reached its objective (within
0.1 %). With ``--figure`` (r = 1), the results over the (t, q_ind) plane with
its infeasible region — the obstacle's included — shaded
(:func:`jdt_pin.viz.plots.corridor_figure`).
"""

from __future__ import annotations

import argparse

from jdt_pin import load_problem
from jdt_pin.app.study import against_local


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("problem", nargs="?", default="planar3_pillar")
    parser.add_argument("--starts", type=int, default=6)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--figure", default=None, help="write the (t, q_ind) figure here (PNG; r = 1)")
    args = parser.parse_args(argv)
    against_local(load_problem(args.problem), "default", args.starts, args.seed, args.figure,
                  out=lambda line: print(line, flush=True))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
