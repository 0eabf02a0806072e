"""The command-line commands, one module each (`HELP`, `add_arguments(parser)`, `run(args) -> int`)."""
