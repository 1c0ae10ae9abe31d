"""One module per ``gym-drex`` verb: ``add_parser(subparsers)`` and ``run(args) -> int``."""
