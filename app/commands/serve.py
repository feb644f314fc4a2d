"""`icivla serve`: the workbench (FastAPI + viser) on 127.0.0.1 (or, with a token, on another --host)."""

from __future__ import annotations


def register(groups) -> None:
    p = groups.add_parser("serve", help="start the workbench (FastAPI + viser UI) on 127.0.0.1")
    p.add_argument("--host", default="127.0.0.1",
                   help="interface to bind; anything but loopback requires a token (see --token)")
    p.add_argument("--port", type=int, default=8000, help="FastAPI port")
    p.add_argument("--viser-port", type=int, default=8080, help="viser UI port")
    p.add_argument("--retriever", metavar="DIR",
                   help="retriever checkpoint for the Retrieval panel, /api/retrieval, embed-on-insert and the "
                        "--policy contexts "
                        "(default: checkpoints/retriever if shipped, else the newest "
                        "<data dir>/retriever/full/cycle_N, if any)")
    p.add_argument("--policy", metavar="DIR",
                   help="trained text-action policy checkpoint for the Instruct panel and /api/runs, with contexts from"
                        " --retriever (default: checkpoints/policy if shipped, else nearest-neighbour replay of the "
                        "library: no training needed)")
    p.add_argument("--tracker-checkpoint", metavar="FILE",
                   help="the learned completion detector (`icivla planner train`): runs advance their subtask when it "
                        "sees the subtask done (default: checkpoints/planner/detector.safetensors if shipped, else the "
                        "simulator's predicates, shown as 'oracle subtask')")
    p.add_argument("--token", default=None,
                   help="the token of a non-loopback --host (default: $ICIVLA_TOKEN, else one generated and printed)")
    p.add_argument("--allow-host", action="append", default=[], metavar="NAME",
                   help="a Host name to accept besides 127.0.0.1/localhost/[::1] (repeatable)")
    p.add_argument("--allow-origin", action="append", default=[], metavar="URL",
                   help="a browser Origin (scheme://host:port) to accept besides same-origin (repeatable)")
    p.add_argument("--max-body-mb", type=float, default=64.0, help="request body limit of the API [MiB] (413 above)")
    p.add_argument("--no-default-library", action="store_true",
                   help="on a data dir without a library, start with an empty one instead of first recording and "
                        "building the default library (`icivla library default`)")
    p.add_argument("--no-shipped-checkpoints", action="store_true",
                   help="ignore checkpoints/ (the shipped retriever, policy and completion detector): what a part's "
                        "flag does not name falls back to the data dir's retriever, nearest-neighbour replay and "
                        "the simulator's predicates")
    p.set_defaults(func=cmd_serve)


def cmd_serve(args) -> int:
    import sys

    from app.checkpoints import ShippedCheckpointError
    from app.serve import run
    from backend.library.first_start import DefaultLibraryError

    try:
        run(host=args.host, api_port=args.port, viser_port=args.viser_port, token=args.token,
            allow_hosts=tuple(args.allow_host), allow_origins=tuple(args.allow_origin),
            max_body_bytes=int(args.max_body_mb * 1024 * 1024), retriever=args.retriever,
            policy=args.policy, tracker_checkpoint=args.tracker_checkpoint,
            default_library=not args.no_default_library, shipped_checkpoints=not args.no_shipped_checkpoints)
    except (ShippedCheckpointError, DefaultLibraryError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # during the first start's library build, before the servers run
        print("interrupted: what was recorded and built is kept; the next start resumes it", file=sys.stderr)
        return 130
    return 0
