"""Bring your own robot: a UR5 (example-robot-data, not shipped with jdt_pin) draws a line.

The whole path a new user takes, in one script: look at the robot, write a
problem file, check it, solve both criteria, plot them and write the offline
browser animation. Run it with ``python examples/ur5_line.py [OUT_DIR]``
(default ``results/ur5_line``); the test suite runs it too.

The UR5 has six joints. For a *position* task (m = 3) that would leave
r = 3 independent joints, far too many for a quick solve, so the last two
wrist joints are locked (the tool's orientation is not controlled anyway)
and the remaining four joints with m = 3 leave r = 1: wrist 1 is the
independent joint, the elbow-and-shoulder chain follows the path.
"""

from __future__ import annotations

import sys
from pathlib import Path

import jdt_pin
from jdt_pin.analysis.check import check_problem
from jdt_pin.viz import plots, viewer

PROBLEM = """
name = "ur5_line"

[robot]
example_robot_data = "ur5"
ee_frame = "tool0"
gravity = true
# wrist 2 and 3 only turn the tool about itself here: locked, they leave n = 4
locked_joints = { wrist_2_joint = -1.5708, wrist_3_joint = 0.0 }

[initial]
unit = "rad"
joints = { shoulder_pan_joint = 0.0, shoulder_lift_joint = -1.2, elbow_joint = 1.5, wrist_1_joint = -1.9 }

[task]
kind = "position"                         # m = 3: the tool0 origin only
waypoints = ["initial", { offset = [0.0, 0.2, 0.0] }]
duration = 2.0                            # [s], for the whole path
scaling = "quintic"

[redundancy]
independent_joints = ["wrist_1_joint"]    # n - m = 4 - 3 = 1

[optimisation]
criterion = "disturbance"
control = "acceleration"
effort_limits = true

# No [grid]: the preset `auto` is derived from the problem (joint range, speeds, T/100 steps).
"""


def main(out: Path) -> None:
    """Write the problem file into ``out``, check it, solve both criteria, write the figures and the animation."""
    out.mkdir(parents=True, exist_ok=True)
    problem_file = out / "ur5_line.toml"
    problem_file.write_text(PROBLEM)
    problem = jdt_pin.load_problem(problem_file)

    lines, good = check_problem(problem, "default")
    print("\n".join(lines))
    if not good:
        raise SystemExit("check found problems (see above)")

    results = {}
    for criterion in ("disturbance", "torque"):
        result = jdt_pin.solve(problem.with_criterion(criterion), "default")
        print(f"{criterion}: {result.status}, objective {result.objective:.6g}")
        if not result.ok:
            raise SystemExit(f"{criterion}: {result.reason}")
        results[criterion] = result
        result.save(out / f"{criterion}.npz")
    written = plots.write_figures(results, out)
    html = viewer.write_html(list(results.values()), out / "animation.html", labels=list(results))
    print("wrote " + ", ".join(str(p) for p in [*written, html]))


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path("results") / "ur5_line")
