"""Bearer tokens with roles, the local token file, and the start-up safety check.

Roles: ``mes`` (jobs), ``operator`` (cell commands, robot motion, teaching), ``viewer`` (read only,
streams). Every role may read. Tokens come from ``auth.*_tokens`` in the config (or the
environment); when none are configured the service uses ``auth.token_file`` and, on first start,
generates it with random tokens (file mode 0600, outside the repository) — :func:`ensure_token_file`.

Refused at start (:func:`check_safe_to_start`): a non-loopback bind without configured tokens (the
generated local file is for a loopback bind only).
"""

from __future__ import annotations

import hmac
import ipaddress
import json
import os
import secrets
from dataclasses import dataclass
from enum import StrEnum
from pathlib import Path

from rog_cell.cell.config import CellConfig
from rog_cell.cell.errors import ConfigError

__all__ = [
    "Principal",
    "Role",
    "TokenRegistry",
    "check_safe_to_start",
    "ensure_token_file",
    "is_loopback",
    "load_tokens",
]


class Role(StrEnum):
    MES = "mes"
    OPERATOR = "operator"
    VIEWER = "viewer"


@dataclass(frozen=True)
class Principal:
    """Who made a request: the role of the token (the token itself is never kept)."""

    role: Role


class TokenRegistry:
    """Token → role lookup with constant-time comparison."""

    def __init__(self, tokens: dict[Role, tuple[str, ...]], *, source: str) -> None:
        self._tokens = [(t.encode(), role) for role, ts in tokens.items() for t in ts]
        self.source = source
        """Where the tokens came from (``config`` or the token file path)."""

    def __len__(self) -> int:
        return len(self._tokens)

    def authenticate(self, token: str | None) -> Principal | None:
        """The principal of ``token``, or ``None`` when it is unknown."""
        if not token:
            return None
        given = token.encode()
        found: Role | None = None
        for known, role in self._tokens:
            if hmac.compare_digest(known, given):
                found = role
        return None if found is None else Principal(found)


def is_loopback(host: str) -> bool:
    """Whether ``host`` is a loopback address (``localhost`` counts)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def check_safe_to_start(config: CellConfig, host: str) -> None:
    """Refuse unsafe combinations before serving.

    Raises:
        ConfigError: a non-loopback bind without tokens configured in the config or environment.
    """
    if not is_loopback(host) and not config.auth.configured():
        raise ConfigError(
            config.source,
            "auth",
            f"binding {host} (not loopback) needs tokens in auth.mes_tokens / operator_tokens / "
            "viewer_tokens (or ROG_CELL_AUTH__*_TOKENS); the generated local token file is for loopback only",
        )


def token_file_path(config: CellConfig) -> Path:
    return Path(config.auth.token_file).expanduser()


def ensure_token_file(config: CellConfig) -> tuple[Path, bool] | None:
    """Create the local token file if the config names no tokens and the file is missing.

    Returns:
        ``(path, created)`` when the local file is used, ``None`` when tokens are configured.

    Raises:
        ConfigError: no tokens configured, no file, and generation is off.
    """
    if config.auth.configured():
        return None
    path = token_file_path(config)
    if path.exists():
        return path, False
    if not config.auth.generate_tokens:
        raise ConfigError(
            config.source, "auth.token_file", f"{path} does not exist and generate_tokens is off"
        )
    path.parent.mkdir(parents=True, exist_ok=True)
    tokens = {role.value: secrets.token_urlsafe(32) for role in Role}
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w", encoding="utf-8") as fh:
        json.dump(tokens, fh, indent=2)
        fh.write("\n")
    return path, True


def load_tokens(config: CellConfig) -> TokenRegistry:
    """The tokens the service accepts (config first, then the local token file).

    Raises:
        ConfigError: the token file is unreadable or malformed.
    """
    auth = config.auth
    if auth.configured():
        return TokenRegistry(
            {Role.MES: auth.mes_tokens, Role.OPERATOR: auth.operator_tokens, Role.VIEWER: auth.viewer_tokens},
            source="config",
        )
    found = ensure_token_file(config)
    assert found is not None
    path = found[0]
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise ConfigError(str(path), "", f"unreadable token file ({exc})") from None
    if not isinstance(data, dict):
        raise ConfigError(str(path), "", "token file must be a JSON object of role -> token")
    tokens: dict[Role, tuple[str, ...]] = {}
    for key, value in data.items():
        try:
            role = Role(key)
        except ValueError:
            raise ConfigError(str(path), key, "unknown role (mes, operator, viewer)") from None
        values = (value,) if isinstance(value, str) else tuple(value)
        if not all(isinstance(v, str) and len(v) >= 16 for v in values):
            raise ConfigError(str(path), key, "tokens must be strings of at least 16 characters")
        tokens[role] = values
    return TokenRegistry(tokens, source=str(path))
