"""``gridswarm router``: a Zenoh router that joins other routers, for a run across a lab.

::

    host A (plant, recorder)              host B (agents 2, 3)          host C (agents 4, 5)
    gridswarm run ... --listen tls/A:7447 gridswarm router              gridswarm router
        --external 2,3,4,5                   --listen tls/B:7447           --listen tls/C:7447
                                             --connect tls/A:7447          --connect tls/A:7447
                                          gridswarm agent --connect tls/B:7447 ...

Each router serves the processes behind it (its switch, its host); Zenoh routes between the
routers itself, so a message crosses each router-to-router link once, whoever reads it. The
router is :mod:`bus.router`, the one a run starts for itself, with ``--connect`` added: it
prints ``READY <locators>`` once it listens and has joined, runs until SIGTERM or SIGINT, and
ends with exit code 2 and one line when it cannot listen or join (within 15 s).

On a secured run every router of the mesh checks the members that join it with the run's
``users.txt`` and ``acl.json`` (``--users``, ``--acl``) and logs in to the routers it joins as
``router/mesh``: the launcher writes that member's credentials and TLS files to
``router-mesh.env`` next to the external agents' (``set -a; . router-mesh.env; set +a``) and
prints the line that starts such a router. A secured mesh is mutual TLS throughout: the
router-to-router links too, where the certificate is what tells a router from a stranger.
"""

from __future__ import annotations

import argparse

__all__ = ["register"]


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``router`` sub-command."""
    from bus.router import add_router_arguments

    p = sub.add_parser("router", help="run a Zenoh router that joins other routers (a mesh)",
                       description="A Zenoh router that joins other routers: "
                       "a run across a lab, its processes behind several routers.")  # fmt: skip
    add_router_arguments(p)
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from bus.router import run

    return run(args, name="gridswarm router")
