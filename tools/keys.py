"""``tabow keys``: CURVE key pairs for a server whose sockets leave the machine."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def cmd_keys(args: argparse.Namespace) -> int:
    from tabow.engine.curve import CLIENTS_DIR, SERVER_NAME, generate_keys

    written = generate_keys(args.dir, tuple(args.clients))
    for path in written:
        print(path)
    for path in written:
        if path.suffix == ".key" and path.with_name(f"{path.name}_secret") not in written:
            print(f"wrote {path} again from {path.name}_secret beside it (the pair is the one already handed out)",
                  file=sys.stderr)
    server = Path(args.dir, f"{SERVER_NAME}.key")
    if server not in written and not server.with_name(f"{SERVER_NAME}.key_secret").exists():
        print(f"kept {server}, a server public key without its secret (a client's folder?): no server pair "
              f"made here; a new client's NAME.key goes into the server's clients/ folder", file=sys.stderr)
        return 0
    kept = [name for name in args.clients if Path(args.dir, CLIENTS_DIR, f"{name}.key_secret") not in written]
    if kept:
        print(f"kept the existing pairs of {', '.join(kept)} (delete their files to replace them)", file=sys.stderr)
    print(f"serve with `tabow serve --curve-keys {args.dir}`; give each client {server} and its own "
          f"clients/NAME.key_secret. A running server reads clients/ again on SIGHUP: it then lets a new NAME.key "
          f"in and cuts off at once the client of one deleted", file=sys.stderr)
    return 0


def key_name(text: str) -> str:
    """An argparse type: a client's key name (see ``engine.curve.check_key_name``)."""
    from tabow.engine.curve import check_key_name

    try:
        return check_key_name(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def add_parsers(sub) -> None:
    p = sub.add_parser("keys", help="generate ZeroMQ CURVE key pairs for `tabow serve --curve-keys`")
    p.add_argument("dir", help="key directory (server pair, clients/ with the allowed clients)")
    p.add_argument("--clients", nargs="+", default=["client"], type=key_name, metavar="NAME",
                   help="client key pairs to create")
    p.set_defaults(func=cmd_keys)
