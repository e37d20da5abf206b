"""Bearer-token authentication for the control API; the token lives in a file only its owner can read."""

from __future__ import annotations

import hmac
import itertools
import math
import stat
from collections import Counter
from collections.abc import Sequence
from pathlib import Path

from vservo.drivers import yaml_file
from vservo.servo.errors import ConfigError

MIN_TOKEN_CHARS = 16
MAX_TOKEN_FILE_BYTES = 4096
GUESSABLE_BITS = 64.0  # below this estimate `vservo check` warns


def read_token(path: str | Path) -> str:
    """The token (the file's first line, stripped). ConfigError when the file is missing, readable by
    group or others (like ssh does with private keys), not UTF-8, or its token is too short or not
    printable ASCII (`token_problem`)."""
    path = Path(path)
    try:
        mode = path.stat().st_mode
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read the API token file: {exc.strerror}") from None
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise ConfigError(f"{path}: API token file must not be accessible by group or others (chmod 600)")
    text = yaml_file.read_text(path, "API token file", error=ConfigError, max_bytes=MAX_TOKEN_FILE_BYTES)
    token = text.strip().splitlines()[0].strip() if text.strip() else ""
    if problem := token_problem(token):
        raise ConfigError(f"{path}: API token {problem}")
    return token


def token_problem(token: str) -> str | None:
    """Why `token` cannot be the API's bearer token, None when it can: at least MIN_TOKEN_CHARS characters
    of printable ASCII without spaces (RFC 6750's b64token is a subset; an HTTP header carries bytes, and a
    "€" would never match what a client sends). Never quotes the token."""
    if len(token) < MIN_TOKEN_CHARS:
        return f"must be at least {MIN_TOKEN_CHARS} characters"
    bad = next((i for i, c in enumerate(token) if not "!" <= c <= "~"), None)
    if bad is not None:
        return (f"must be printable ASCII without spaces: character {bad + 1} is not (make one: "
                "head -c 32 /dev/urandom | base64)")
    return None


def estimated_bits(token: str) -> float:
    """A guessability estimate of `token` in bits: its length times the Shannon entropy of its characters'
    frequencies, or of the steps between neighbouring characters when that is less (0 for "aaaa…" and
    for "abcd…", about 6 bits a character for base64 of random bytes). An upper bound for a word, about
    right for random characters."""
    steps = [ord(b) - ord(a) for a, b in itertools.pairwise(token)]
    return len(token) * min(_entropy(token), _entropy(steps)) if len(token) > 1 else 0.0


def _entropy(symbols: Sequence) -> float:
    """Shannon entropy (bits a symbol) of the symbols' frequencies."""
    n = len(symbols)
    return max(0.0, -sum(c / n * math.log2(c / n) for c in Counter(symbols).values()))


def authorized(header: str | None, token: str) -> bool:
    """True for `Authorization: Bearer <token>`; constant-time comparison."""
    if not header:
        return False
    scheme, _, given = header.partition(" ")
    return scheme.lower() == "bearer" and hmac.compare_digest(given.strip().encode(), token.encode())
