"""`icivla serve`: the workbench (FastAPI + viser) on 127.0.0.1."""

from __future__ import annotations


def register(groups) -> None:
    p = groups.add_parser("serve", help="start the workbench (FastAPI + viser UI) on 127.0.0.1")
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=8000, help="FastAPI port")
    p.add_argument("--viser-port", type=int, default=8080, help="viser UI port")
    p.add_argument("--retriever", metavar="DIR",
                   help="retriever checkpoint for the Retrieval panel, /api/retrieval and embed-on-insert "
                        "(default: the newest <data dir>/retriever/full/cycle_N, if any)")
    p.set_defaults(func=cmd_serve)


def cmd_serve(args) -> int:
    from app.serve import run

    run(host=args.host, api_port=args.port, viser_port=args.viser_port, retriever=args.retriever)
    return 0
