"""Bearer-token authentication for the control API; the token lives in a file only its owner can read."""

from __future__ import annotations

import hmac
import stat
from pathlib import Path

from vservo.servo.errors import ConfigError

MIN_TOKEN_CHARS = 16


def read_token(path: str | Path) -> str:
    """The token (the file's first line, stripped). ConfigError when the file is missing, empty, too
    short or readable by group or others (like ssh does with private keys)."""
    path = Path(path)
    try:
        mode = path.stat().st_mode
        text = path.read_text()
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read the API token file: {exc.strerror}") from None
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise ConfigError(f"{path}: API token file must not be accessible by group or others (chmod 600)")
    token = text.strip().splitlines()[0].strip() if text.strip() else ""
    if len(token) < MIN_TOKEN_CHARS:
        raise ConfigError(f"{path}: API token must be at least {MIN_TOKEN_CHARS} characters")
    return token


def authorized(header: str | None, token: str) -> bool:
    """True for `Authorization: Bearer <token>`; constant-time comparison."""
    if not header:
        return False
    scheme, _, given = header.partition(" ")
    return scheme.lower() == "bearer" and hmac.compare_digest(given.strip().encode(), token.encode())
