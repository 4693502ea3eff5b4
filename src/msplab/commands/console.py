"""``msplab console``: the operator console (thesis figs. 4.8 and 4.9) as a page on http://127.0.0.1.

Serves :class:`msplab.console.core.Console` through :mod:`msplab.console.server` until
interrupted (Ctrl-C disarms the nodes and closes the link). ``--backend`` connects at start;
otherwise the page's "connect" does.
"""

from __future__ import annotations

import argparse
import time

from msplab.commands.common import CliError, add_params_options, params_from_args
from msplab.console.core import BACKENDS, Console, ConsoleError
from msplab.console.server import ConsoleServer


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``console``."""
    parser = subparsers.add_parser("console", help="operator console: a page on http://127.0.0.1")
    parser.add_argument("--port", type=int, default=8765, help="port on 127.0.0.1 (default 8765; 0: any free one)")
    parser.add_argument("--backend", choices=BACKENDS, help="connect at start: twin (real time) or can")
    parser.add_argument("--interface", default="virtual", help="python-can interface for --backend can (default virtual)")
    parser.add_argument("--channel", default="msplab-console", help="python-can channel (default msplab-console)")
    parser.add_argument("--history", default="console-history.jsonl", metavar="FILE",
                        help="command history, JSON lines, appended (default console-history.jsonl)")
    parser.add_argument("--duration", type=float, help="serve this long, s, then stop (default: until Ctrl-C)")
    add_params_options(parser)
    parser.set_defaults(func=_console)


def _console(args: argparse.Namespace) -> int:
    if not 0 <= args.port <= 65535:
        raise CliError(f"--port {args.port}: must be in 0..65535")
    console = Console(params_from_args(args), history=args.history)
    try:
        server = ConsoleServer(console, args.port)
    except OSError as err:
        raise CliError(f"--port {args.port}: cannot serve on 127.0.0.1: {err}") from None
    if args.backend:
        try:
            console.command("connect", backend=args.backend, interface=args.interface, channel=args.channel)
        except ConsoleError as err:
            raise CliError(str(err)) from None
    print(f"msplab console on {server.url} (history: {args.history}); Ctrl-C to stop", flush=True)
    with server:
        try:
            end = None if args.duration is None else time.monotonic() + args.duration
            while end is None or time.monotonic() < end:
                time.sleep(0.2)
        except KeyboardInterrupt:
            pass
        finally:
            if console.interface is not None:
                console.command("disconnect")
    return 0
