"""The global solver: dynamic programming over the independent joints' state (:func:`solve`)."""

from .discretisation import StateGrid, discretise
from .driver import solve
from .table import DynamicsTable, NodeData

__all__ = ["DynamicsTable", "NodeData", "StateGrid", "discretise", "solve"]
