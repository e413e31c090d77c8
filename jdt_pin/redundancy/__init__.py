"""Redundancy resolution's parameterization: the independent joints' motion -> the whole arm's."""

from .map import IKSolution, RedundancyMap
from .polynomial import NodePolynomial

__all__ = ["IKSolution", "NodePolynomial", "RedundancyMap"]
