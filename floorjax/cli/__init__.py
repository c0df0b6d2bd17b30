"""The ``floorjax`` command line. Each subcommand is a module ``cmd_<name>.py`` in this package exposing
``NAME``, ``HELP``, ``add_arguments(parser)`` and ``run(args) -> int``; ``main`` discovers them, so stages add
commands without touching a shared file."""
