"""The peak criteria: max-plus DP against brute force, a lower worst instant than the integral's optimum."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from conftest import ROBOTS, planar3_spec

import jdt_pin
from jdt_pin.dp.discretisation import discretise
from jdt_pin.dp.stage import build_stage
from jdt_pin.dp.table import DynamicsTable
from jdt_pin.errors import ArgumentError
from jdt_pin.problem.file import problem_from_dict

DT = 1.01 / 4  # four stages
DW = 0.4  # velocity step [rad/s]; accelerations step DW / DT, positions DW DT / 2: every landing is a node


def _tiny_problem(criterion):
    spec = planar3_spec(dt=DT, knot_position_step=0.05, knot_dt=0.05, joint3={
        "position": [-0.6, 1.6, DW * DT / 2], "velocity": [-3 * DW, 3 * DW, DW],
        "control": [-3 * DW / DT, 3 * DW / DT, DW / DT]})
    spec["optimisation"].update(criterion=criterion, control="acceleration")
    return problem_from_dict(spec, base_dir=ROBOTS)


def _brute_force(problem):
    """The smallest over every control sequence of max_k P_k, with P from the same node data the DP uses."""
    grid = problem.grid("test")
    lattice = discretise(problem, grid)
    (x_axis,), (w_axis,) = lattice.position_axes, lattice.velocity_axes
    table = DynamicsTable(problem.redundancy, problem.q0, [[x_axis[0], x_axis[-1]]], problem.task.duration,
                          grid.knot_position_step, grid.knot_dt)
    N, dt = lattice.n_steps, lattice.dt
    stages = [build_stage(problem, table.nodes(t, lattice.positions), lattice.velocities) for t in lattice.times[:N]]
    controls = lattice.acceleration_axes[0]
    x0 = x_axis[lattice.start]
    best = np.inf
    for sequence in itertools.product(controls, repeat=N - 1):
        x, w, worst = x0, 0.0, 0.0
        for k in range(N):
            a = sequence[k] if k < N - 1 else -w / dt  # the last step stops the arm
            i = int(round((x - x_axis[0]) / (x_axis[1] - x_axis[0])))
            j = int(round((w - w_axis[0]) / (w_axis[1] - w_axis[0])))
            if not (0 <= i < len(x_axis) and 0 <= j < len(w_axis)) or not stages[k].ok[i, j]:
                worst = np.inf
                break
            assert abs(a) <= controls[-1] + 1e-9
            s = stages[k]
            worst = max(worst, s.p0[i, j] + s.p1[i, j, 0] * a + s.p2[i, j, 0, 0] * a * a)
            x, w = x + w * dt + 0.5 * a * dt * dt, w + a * dt
        best = min(best, worst)
    return best, len(controls) ** (N - 1)


@pytest.mark.parametrize("criterion", ["peak_disturbance", "peak_torque"])
def test_max_plus_recursion_equals_brute_force_on_a_tiny_grid(criterion):
    problem = _tiny_problem(criterion)
    result = jdt_pin.solve(problem, "test")
    expected, sequences = _brute_force(problem)
    assert sequences == 7 ** 3 and np.isfinite(expected)
    assert result.meta.objective_dp == pytest.approx(expected, rel=1e-9)
    # on this lattice the DP's motion is one of the enumerated ones: its re-evaluated peak is the prediction,
    # up to the knot table's interpolation of the node data
    P = result.P1 if criterion == "peak_disturbance" else result.P2
    assert result.meta.objective == pytest.approx(P[:-1].max())
    assert result.meta.objective == pytest.approx(expected, rel=2e-3)


def test_the_peak_criterion_lowers_the_worst_instant():
    """The paper's problem on a coarse grid: max P1 below the ∫P1-optimal motion's, at a higher ∫P1."""
    spec = planar3_spec(dt=0.0202, joint3={"position": [-1.5707963, 1.5707963, 0.02],
                                           "velocity": [-3.14159, 3.14159, 0.1], "control": [-10.0, 10.0, 0.5]})
    problem = problem_from_dict(spec, base_dir=ROBOTS)
    integral = jdt_pin.solve(problem, "test")
    peak = jdt_pin.solve(problem.with_criterion("peak_disturbance"), "test")
    assert integral.ok and peak.ok and peak.meta.polish is None  # a peak criterion is not polished
    assert peak.meta.objective == pytest.approx(peak.P1[:-1].max())
    assert peak.meta.objective < 0.85 * integral.P1[:-1].max()
    assert peak.meta.integral_P1 > integral.meta.integral_P1


def test_smooth_local_optimisers_refuse_a_peak_criterion():
    from jdt_pin.analysis.local import local_optimum
    from jdt_pin.dp.polish import polish

    problem = _tiny_problem("peak_disturbance")
    with pytest.raises(ArgumentError, match="not smooth"):
        local_optimum(problem, "test")
    result = jdt_pin.solve(problem, "test")
    with pytest.raises(ArgumentError, match="not smooth"):
        polish(problem, result, "test")


def test_a_peak_bound_holds_at_every_sample_after_the_polish(tmp_path):
    """∫P1 subject to max P1 <= 1300 on the paper's problem (coarse grid): the bound holds, ∫P1 rises a little."""
    from conftest import base_toml, write_toml

    free = jdt_pin.solve(jdt_pin.load_problem(write_toml(tmp_path, base_toml())), "tiny")
    path = write_toml(tmp_path, base_toml(extra="[optimisation]\npeak_bound = 1300.0"), "b.toml")
    problem = jdt_pin.load_problem(path)
    assert problem.peak_bound == 1300.0
    bounded = jdt_pin.solve(problem, "tiny")
    assert free.ok and bounded.ok and bounded.meta.polish.accepted
    assert free.P1[:-1].max() > 1350.0  # the bound is active
    assert bounded.P1[:-1].max() <= 1300.0 * (1 + 1e-3)
    assert free.meta.objective < bounded.meta.objective < 1.1 * free.meta.objective
    assert bounded.meta.peak_bound == 1300.0
    with pytest.raises(jdt_pin.ProblemError, match="minimises the peak itself"):
        problem.with_criterion("peak_disturbance").with_peak_bound(1300.0)
    assert problem.with_criterion("peak_disturbance").peak_bound is None


def test_jdt_study_sets_a_peak_criterion_against_the_integrals_optimum(tmp_path, capsys):
    """`jdt study P --criterion peak_disturbance --against-local K`: the DP's max P1 against the ∫P1 optimum's."""
    from conftest import base_toml, write_toml

    from jdt_pin.app.cli import main

    path = write_toml(tmp_path, base_toml())
    assert main(["study", str(path), "--preset", "tiny", "--criterion", "peak_disturbance",
                 "--against-local", "2"]) == 0
    out = capsys.readouterr().out
    rows = {line.split(" | ")[0].lstrip("| "): line.split(" | ") for line in out.splitlines()
            if line.startswith("| DP")}
    peak, integral = rows["DP, max_k P1 (max-plus)"], rows["DP + polish minimising ∫P1 (the integral's optimum)"]
    for row in (peak, integral):  # objective = the worst instant, beside each motion's own integral
        assert float(row[1]) == pytest.approx(float(row[2]), rel=1e-3) and row[5].startswith("∫P1 = ")
    assert "refused" in out and "not smooth" in out  # no local optimiser takes max_k P
    # the options belong to --against-local
    assert main(["study", str(path), "--peak-bound", "100"]) == 2
    assert "--peak-bound needs --against-local" in capsys.readouterr().err


def test_the_bounded_form_is_a_criterion_on_the_command_line(tmp_path, capsys):
    """`jdt solve P --criterion 'disturbance<=B'` is `--criterion disturbance --peak-bound B`; bad forms exit 2."""
    from conftest import base_toml, write_toml

    from jdt_pin.app.cli import main

    path = write_toml(tmp_path, base_toml())
    spelled, option = tmp_path / "spelled.npz", tmp_path / "option.npz"
    assert main(["solve", str(path), "--preset", "tiny", "--criterion", "disturbance<=1300", "-o", str(spelled),
                 "--quiet"]) == 0
    assert main(["solve", str(path), "--preset", "tiny", "--criterion", "disturbance", "--peak-bound", "1300",
                 "-o", str(option), "--quiet"]) == 0
    a, b = jdt_pin.load_result(spelled), jdt_pin.load_result(option)
    assert a.meta.peak_bound == b.meta.peak_bound == 1300.0 and a.meta.criterion.name == "disturbance"
    assert a.meta.objective == pytest.approx(b.meta.objective, rel=1e-12)
    assert a.P1[:-1].max() <= 1300.0 * (1 + 1e-3)
    capsys.readouterr()
    for bad, message in ((["--criterion", "peak_torque<=5"], "NAME<=B with NAME one of disturbance, torque"),
                         (["--criterion", "disturbance<=lots"], "the bound after '<=' must be a number")):
        with pytest.raises(SystemExit) as usage:  # argparse's usage error
            main(["solve", str(path), "--preset", "tiny", *bad])
        assert usage.value.code == 2 and message in capsys.readouterr().err
    assert main(["solve", str(path), "--preset", "tiny", "--criterion", "disturbance<=1300", "--peak-bound",
                 "1200"]) == 2
    assert "two peak bounds" in capsys.readouterr().err
