"""``rog-cell serve``: run the cell controller service with uvicorn (one process, one loop)."""

from __future__ import annotations

import argparse


def add_parser(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--config",
        default=None,
        help="cell YAML file (default: $ROG_CELL_CONFIG or the shipped config/cell.yaml)",
    )
    parser.add_argument("--host", default=None, help="bind address (default: server.host, 127.0.0.1)")
    parser.add_argument("--port", type=int, default=None, help="HTTP port (default: server.port, 8000)")


def run(args: argparse.Namespace) -> int:
    import uvicorn

    from rog_cell.cell.config import load_config
    from rog_cell.cell.errors import ConfigError
    from rog_cell.server.app import create_app
    from rog_cell.server.auth import check_safe_to_start, ensure_token_file

    cfg = load_config(args.config)
    server_cfg = cfg.server
    host = args.host or server_cfg.host
    port = server_cfg.port if args.port is None else args.port
    try:
        check_safe_to_start(cfg, host)
        local = ensure_token_file(cfg)
    except ConfigError as exc:
        print(f"rog-cell: refusing to start: {exc}", flush=True)
        return 2
    if local is not None:
        path, created = local
        print(f"rog-cell: {'generated' if created else 'using'} local API tokens in {path}", flush=True)
    app = create_app(cfg)
    print(f"rog-cell: serving '{cfg.name}' from {cfg.source} on http://{host}:{port}", flush=True)
    # No reload and no workers: one process owns the cell (reference/stack.md §1).
    uvicorn.run(app, host=host, port=port, log_level=server_cfg.log_level, ws="auto")
    return 0
