"""One module per `icivla` command group; each has `register(subparsers)`."""
