"""Property-based run of the OpenAPI document (schemathesis) against a real uvicorn server.

Every operation is called with generated data and the token of a role it allows (``x-roles``);
no answer may be a 500, and every answer must match the documented status codes, content types
and schemas. ``positive_data_acceptance`` is excluded: semantic rules (unit quaternions, rigid
matrices, the workspace, the cell state) are not expressible in JSON Schema, so schema-valid data
is rightly refused with 4xx.
"""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import hypothesis
import pytest
import schemathesis
import uvicorn
from schemathesis.specs.openapi.checks import positive_data_acceptance

from rog_cell.cell.config import load_config
from rog_cell.server.app import create_app

TOKENS = {
    "mes": "mes-token-0123456789abcdef",
    "operator": "operator-token-0123456789ab",
    "viewer": "viewer-token-0123456789abcd",
}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="module")
def base_url(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    tmp: Path = tmp_path_factory.mktemp("schema")
    cfg = load_config(
        env={
            "ROG_CELL_ROBOT__TIME_SCALE": "50",
            "ROG_CELL_PERCEPTION__SEGMENTER__BACKEND": "truth",
            "ROG_CELL_DATABASE__PATH": str(tmp / "cell.db"),
            "ROG_CELL_AUTH__MES_TOKENS": f"[{TOKENS['mes']}]",
            "ROG_CELL_AUTH__OPERATOR_TOKENS": f"[{TOKENS['operator']}]",
            "ROG_CELL_AUTH__VIEWER_TOKENS": f"[{TOKENS['viewer']}]",
            "ROG_CELL_AUTH__TOKEN_FILE": str(tmp / "tokens.json"),
        }
    )
    port = _free_port()
    server = uvicorn.Server(uvicorn.Config(create_app(cfg), host="127.0.0.1", port=port, log_level="error"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 30
    while not server.started and time.monotonic() < deadline:
        time.sleep(0.05)
    assert server.started
    yield f"http://127.0.0.1:{port}"
    server.should_exit = True
    thread.join(timeout=15)


def test_no_500_and_responses_match_the_schema(base_url: str) -> None:
    schema = schemathesis.openapi.from_url(f"{base_url}/api/v1/openapi.json")
    operations = [result.ok() for result in schema.get_all_operations()]
    assert len(operations) >= 15
    for operation in operations:
        _check_operation(operation, base_url)


def _check_operation(operation: Any, base_url: str) -> None:
    roles = operation.definition.raw.get("x-roles", ["viewer"])
    headers = {"Authorization": f"Bearer {TOKENS[roles[0]]}"}

    @hypothesis.given(case=operation.as_strategy())
    @hypothesis.settings(
        max_examples=12,
        deadline=None,
        suppress_health_check=list(hypothesis.HealthCheck),
        derandomize=True,
        database=None,
    )
    def check(case: schemathesis.Case) -> None:
        case.call_and_validate(base_url=base_url, headers=headers, excluded_checks=[positive_data_acceptance])

    check()
