"""Pinning-set selection for cooperative secondary control (Talebi et al., Sections III-IV).

Which DGs should receive the voltage and frequency references so that the errors of the
distributed secondary control decay fastest (Pinning Problem 1, given m pins), or with the fewest
pins for a desired rate (Problem 2)? Everything here is a pure function of a communication graph
(:mod:`selector.graphs`; generated ones, and a graph argument of any form, in
:mod:`selector.generators`): phi(Z) and its spectrum (:mod:`selector.spectral`), the paper's path
and degree measures and Algorithms 1-2 (:mod:`selector.paper`), the Appendix bounds
(:mod:`selector.bounds`), comparison methods (:mod:`selector.methods`), :func:`select`, and the
consensus as the agents run it, sampled with late neighbour values (:mod:`selector.sampled`).

Examples
--------
>>> import selector
>>> s = selector.select("ring5", rate=10, method="paper")
>>> s.pins, s.ties
((2,), ((2,), (3,)))
"""

from typing import TYPE_CHECKING

from selector.exceptions import (
    ExactLimitError,
    GraphError,
    NoSpanningTreeError,
    ParameterError,
    SelectorError,
)

if TYPE_CHECKING:
    from selector.bounds import corrected_bounds, layers, paper_bounds
    from selector.generators import GraphSpec, generate, load_graph, parse_spec
    from selector.graphs import (
        BUILTIN,
        adjacency,
        builtin,
        laplacian,
        parse_edgelist,
        read_edgelist,
    )
    from selector.methods import METHODS
    from selector.paper import algorithm1, algorithm2, deg, path, path_length
    from selector.sampled import iteration_matrix, sampled_radius, sampled_rate
    from selector.selection import Selection, select
    from selector.spectral import left_null_vector, phi, phi_sym, pinned_matrix

_WHERE = {
    "corrected_bounds": "selector.bounds",
    "layers": "selector.bounds",
    "paper_bounds": "selector.bounds",
    "BUILTIN": "selector.graphs",
    "adjacency": "selector.graphs",
    "builtin": "selector.graphs",
    "laplacian": "selector.graphs",
    "parse_edgelist": "selector.graphs",
    "read_edgelist": "selector.graphs",
    "GraphSpec": "selector.generators",
    "generate": "selector.generators",
    "load_graph": "selector.generators",
    "parse_spec": "selector.generators",
    "METHODS": "selector.methods",
    "algorithm1": "selector.paper",
    "algorithm2": "selector.paper",
    "deg": "selector.paper",
    "path": "selector.paper",
    "path_length": "selector.paper",
    "iteration_matrix": "selector.sampled",
    "sampled_radius": "selector.sampled",
    "sampled_rate": "selector.sampled",
    "Selection": "selector.selection",
    "select": "selector.selection",
    "left_null_vector": "selector.spectral",
    "phi": "selector.spectral",
    "phi_sym": "selector.spectral",
    "pinned_matrix": "selector.spectral",
}
"""Where each public name lives: imported on first use, so that importing one module of the
package (e.g. :mod:`selector.graphs`) does not import scipy through all the others."""


__all__ = [
    "BUILTIN",
    "METHODS",
    "ExactLimitError",
    "GraphError",
    "GraphSpec",
    "NoSpanningTreeError",
    "ParameterError",
    "Selection",
    "SelectorError",
    "adjacency",
    "algorithm1",
    "algorithm2",
    "builtin",
    "corrected_bounds",
    "deg",
    "generate",
    "iteration_matrix",
    "laplacian",
    "layers",
    "left_null_vector",
    "load_graph",
    "paper_bounds",
    "parse_edgelist",
    "parse_spec",
    "path",
    "path_length",
    "phi",
    "phi_sym",
    "pinned_matrix",
    "read_edgelist",
    "sampled_radius",
    "sampled_rate",
    "select",
]


def __getattr__(name: str) -> object:
    """Import a public name's module on first use (PEP 562)."""
    module = _WHERE.get(name)
    if module is None:
        raise AttributeError(f"module 'selector' has no attribute {name!r}")
    import importlib

    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value
