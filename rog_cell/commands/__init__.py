"""Subcommands of ``rog-cell``: each module has ``add_parser(parser)`` and ``run(args) -> int``.

Modules import their heavy dependencies (torch, the server) inside ``run`` so that building the
parser stays fast.
"""
