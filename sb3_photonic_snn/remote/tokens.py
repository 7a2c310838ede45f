"""Who is calling the chip server: named tokens, each one revocable, checked against their hashes.

A tokens file is JSON, one entry per user, ``{"alice": "sha256:<64 hex digits>", ...}``; the server keeps
no token, only its SHA-256.  :func:`issue` adds a user (a fresh 256-bit token, printed once) and
:func:`revoke` removes one; the server reads the file again when it changes, so a revoked token is
refused from its next call on, without a restart.  The caller's identity is the name of the token it
presents, which no other token holder can claim.  No RL imports.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import math
import os
import re
import secrets
import string
import threading
from pathlib import Path

TOKEN_ENV = "SB3_PHOTONIC_CHIP_TOKEN"
TOKEN_BITS = 128  # the least entropy a token may have, estimated from its length and character classes
TOKEN_FIX = 'make one with: python -c "import secrets; print(secrets.token_urlsafe(32))"'
SHARED = "token"  # the one user of a server started with a single token
_HASH = re.compile(r"^sha256:[0-9a-f]{64}$")
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._@-]{0,63}$")


def token_bits(token: str) -> float:
    """An upper estimate of a token's entropy: its length times log2 of the alphabet its character
    classes span (lower case, upper case, digits, the rest of printable ASCII); a token of fewer than 8
    distinct characters counts each distinct one once (a short pattern repeated)."""
    classes = [string.ascii_lowercase, string.ascii_uppercase, string.digits, string.punctuation]
    pool = sum(len(c) for c in classes if any(ch in c for ch in token))
    pool += len({ch for ch in token if not any(ch in c for c in classes)})  # anything else, as itself
    symbols = len(token) if len(set(token)) >= 8 else len(set(token))
    return symbols * math.log2(max(pool, 1))


def check_token(token: str) -> None:
    """ValueError for a token a guess could find: under :data:`TOKEN_BITS` bits, with the fix."""
    if not token:
        raise ValueError(
            f"the chip server needs a token (--token-file, --tokens-file or the {TOKEN_ENV} variable)"
        )
    bits = token_bits(token)
    if bits < TOKEN_BITS:
        raise ValueError(
            f"the token has about {bits:.0f} bits of entropy, under the {TOKEN_BITS} needed: {TOKEN_FIX}"
        )


def digest(token: str) -> str:
    """What a tokens file keeps of a token."""
    return "sha256:" + hashlib.sha256(token.encode()).hexdigest()


def check_private(path: Path) -> None:
    """ValueError for a secrets file others can read (as ssh refuses such a key), with the fix."""
    if path.stat().st_mode & 0o077:
        raise ValueError(f"{path} is readable by others: chmod 600 {path}")


class TokenTable:
    """The users a server answers: name -> token hash, from a tokens file (read again when it changes)
    or from one shared token (the single user :data:`SHARED`).

    :param hashes: name -> ``sha256:...``.
    :param path: the tokens file they came from, or None.
    """

    def __init__(self, hashes: dict[str, str], path: Path | None = None) -> None:
        self.path, self._stamp = path, None if path is None else _stamp(path)
        self.hashes = _checked(hashes, path)
        self._lock = threading.Lock()

    @staticmethod
    def single(token: str) -> TokenTable:
        check_token(token)
        return TokenTable({SHARED: digest(token)})

    @staticmethod
    def load(path: str | Path) -> TokenTable:
        path = Path(path)
        if not path.is_file():
            raise ValueError(f"tokens file not found: {path} (make one with --issue NAME)")
        check_private(path)
        return TokenTable(_read(path), path)

    def identify(self, bearer: str) -> str | None:
        """The name of the user whose token ``bearer`` (``"Bearer TOKEN"``) carries, or None.  Every
        entry is compared, in constant time, whichever matches."""
        self._reload()
        token = bearer[len("Bearer ") :] if bearer.startswith("Bearer ") else None
        given = digest(token if token is not None else secrets.token_hex(16)).encode()
        found = None
        for name, expected in self.hashes.items():
            if hmac.compare_digest(given, expected.encode()) and token is not None:
                found = name
        return found

    def _reload(self) -> None:
        if self.path is None:
            return
        with self._lock:
            stamp = _stamp(self.path)
            if stamp != self._stamp:  # an issue or a revocation since the last call
                try:
                    check_private(self.path)
                    self.hashes, self._stamp = _checked(_read(self.path), self.path), stamp
                except (OSError, ValueError):  # half-written or unreadable: no one until it is whole
                    self.hashes, self._stamp = {}, stamp


def issue(path: str | Path, name: str) -> str:
    """Add user ``name`` to the tokens file (made, private, if missing) with a fresh token; returns the
    token, which is shown once and never stored."""
    path = Path(path)
    if not _NAME.match(name):
        raise ValueError(
            f"a user name is 1-64 letters, digits or ._@- (starting with a letter or digit), got {name!r}"
        )
    hashes = _read(path) if path.is_file() else {}
    if name in hashes:
        raise ValueError(f"{name!r} has a token already: --revoke {name} first to rotate it")
    token = secrets.token_urlsafe(32)
    _write(path, {**hashes, name: digest(token)})
    return token


def revoke(path: str | Path, name: str) -> None:
    """Remove user ``name`` from the tokens file: its token is refused from the server's next call."""
    path = Path(path)
    hashes = _read(path) if path.is_file() else {}
    if name not in hashes:
        raise ValueError(f"no user {name!r} in {path}; users: {sorted(hashes) or 'none'}")
    del hashes[name]
    _write(path, hashes)


def _read(path: Path) -> dict[str, str]:
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise ValueError(f"{path}: not a tokens file (JSON of name -> sha256:...): {err}") from err
    if not isinstance(data, dict):
        raise ValueError(f"{path}: not a tokens file (JSON of name -> sha256:...)")
    return data


def _checked(hashes: dict[str, str], path: Path | None) -> dict[str, str]:
    where = path or "the token table"
    for name, value in hashes.items():
        if not isinstance(name, str) or not _NAME.match(name):
            raise ValueError(f"{where}: bad user name {name!r}")
        if not isinstance(value, str) or not _HASH.match(value):
            raise ValueError(f"{where}: the entry of {name!r} is not sha256:<64 hex digits>")
    return dict(hashes)


def _write(path: Path, hashes: dict[str, str]) -> None:
    """Written whole and private: a temporary file of mode 600, then a rename."""
    partial = path.with_name(path.name + ".partial")
    fd = os.open(partial, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        json.dump(hashes, f, indent=1, sort_keys=True)
    os.chmod(partial, 0o600)
    os.replace(partial, path)


def _stamp(path: Path) -> tuple[int, int, int] | None:
    try:
        s = path.stat()
    except OSError:
        return None
    return (s.st_mtime_ns, s.st_size, s.st_ino)
