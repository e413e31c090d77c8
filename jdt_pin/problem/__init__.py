"""The problem: what to optimise (criterion), over which motions (task + independent joints), on which grid."""

from .criteria import BUILTIN_CRITERIA, Criterion, get_criterion
from .file import load_problem, problem_from_dict
from .grid import Grid, JointGrid, Range, parse_grid
from .problem import CONTROL_TYPES, Problem, build_problem
from .shipped import problem_path, robots_dir, shipped_problems

__all__ = [
    "BUILTIN_CRITERIA",
    "CONTROL_TYPES",
    "Criterion",
    "Grid",
    "JointGrid",
    "Problem",
    "Range",
    "build_problem",
    "get_criterion",
    "load_problem",
    "parse_grid",
    "problem_from_dict",
    "problem_path",
    "robots_dir",
    "shipped_problems",
]
