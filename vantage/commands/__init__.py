"""The commands of ``vantage`` beyond plan, bench and camera; imported only when one of them runs.

`cluster`: router, dispatcher, worker, up, run; `jobs`: submit, status, result, cancel,
dead-letters; `audit`: audit and replay; `reach`: a plan's reachability on the cell;
`plan_output` writes a plan with its pictures, which `rebuild` reconstructs from the plan file;
`errors`: the boundary that turns what any of them raises into one line and an exit code.
"""

from __future__ import annotations

import argparse
import logging
import sys

__all__ = ["run"]


def run(args: argparse.Namespace) -> int:
    """Dispatch a parsed command."""
    logging.basicConfig(
        level=logging.INFO, format="%(asctime)s %(name)s %(message)s", stream=sys.stderr
    )
    from vantage.commands import audit, certs, cluster, export, jobs, reach

    handler = {
        "router": cluster.router,
        "dispatcher": cluster.dispatcher,
        "worker": cluster.worker,
        "up": cluster.up,
        "run": cluster.run,
        "submit": jobs.submit,
        "status": jobs.status,
        "result": jobs.result,
        "cancel": jobs.cancel,
        "dead-letters": jobs.dead_letters,
        "robot": jobs.robot,
        "audit": audit.audit,
        "reach": reach.reach,
        "replay": audit.replay,
        "certs": certs.certs,
        "export": export.export,
    }[args.command]
    return handler(args)
