"""`gatekeeper http key add NAME | list | remove NAME`: the named API keys of the web page and API.

A key is printed once, when it is made; the queue keeps only its hash (http-keys.json, mode
0600, in the queue folder: run this as the daemon's user). The running daemon sees a new or
removed key at its next request.
"""

from __future__ import annotations

import argparse
import datetime as dt

__all__ = ["add_arguments", "run"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("what", choices=["key"])
    parser.add_argument("action", choices=["add", "list", "remove"])
    parser.add_argument("name", nargs="?", help="the key's name (journaled as the actor of its changes)")
    parser.add_argument("--config", metavar="FILE")
    parser.add_argument("--queue", metavar="DIR")


def run(args: argparse.Namespace) -> int:
    from gatekeeper.daemon import control
    from gatekeeper.errors import GatekeeperError
    from gatekeeper.http.keys import KeyStore

    queue, _config = control.open_queue(args.config, args.queue)
    queue.close()
    keys = KeyStore(queue.root)
    if args.action == "list":
        for entry in keys.names():
            made = dt.datetime.fromtimestamp(entry["created"]).strftime("%Y-%m-%d %H:%M") if entry["created"] else "?"
            print(f"{entry['name']:<24} made {made}")
        return 0
    if not args.name:
        raise GatekeeperError(f"`gatekeeper http key {args.action}` needs a key NAME")
    if args.action == "add":
        key = keys.add(args.name)
        print(key)
        print(f"(the key for {args.name!r}: shown this once; send it as X-Api-Key, or log in to the page with it)",
              flush=True)
    else:
        keys.remove(args.name)
        print(f"removed the key {args.name!r}")
    return 0
