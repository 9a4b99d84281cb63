"""Who may drive a co-simulation: the shared-secret token and the server address.

A run has one token (:func:`resolve_token`: ``--token``, else the environment variable
:data:`TOKEN_ENV`, else a fresh :func:`secrets.token_urlsafe`). The server writes it to
``<out>/<site>/cosim/token`` (:data:`TOKEN_FILE`, mode 0600, so scripts on the same machine can
read it) and requires it as the ``token`` key of ``hello``; a wrong or missing token gets the
``unauthorized`` error and the connection is closed, the run goes on. Tokens are compared in
constant time (:func:`token_matches`).

:func:`bind_address` resolves ``--host`` (an IPv4 or IPv6 literal or a host name) to the socket
family and address to bind.
"""

from __future__ import annotations

import hmac
import ipaddress
import os
import secrets
import socket
from pathlib import Path

from citysim_twin.errors import UserInputError

TOKEN_ENV = "CITYSIM_TWIN_COSIM_TOKEN"
"""Environment variable holding the token (server: when ``--token`` is not given; client: when
no ``token`` argument is given)."""
TOKEN_FILE = "token"
"""Name of the token file in the run's output folder."""
TOKEN_BYTES = 24
"""Random bytes of a generated token (32 URL-safe characters)."""
MAX_TOKEN_CHARS = 256


def new_token() -> str:
    """A fresh random token (URL-safe text)."""
    return secrets.token_urlsafe(TOKEN_BYTES)


def resolve_token(given: str | None = None) -> tuple[str, str]:
    """(token, where it came from): ``given`` ("--token"), :data:`TOKEN_ENV` ("environment") or
    a new one ("generated"). A given token must be 8..256 printable characters."""
    for origin, name, token in (("--token", "--token", given),
                                ("environment", TOKEN_ENV, os.environ.get(TOKEN_ENV))):
        if token:
            if (not 8 <= len(token) <= MAX_TOKEN_CHARS or not token.isprintable()
                    or token.strip() != token):
                raise UserInputError(f"{name}: expected a token of 8 to {MAX_TOKEN_CHARS} "
                                     "printable characters without surrounding spaces")
            return token, origin
    return new_token(), "generated"


def write_token_file(folder: Path, token: str) -> Path:
    """Write ``token`` to ``folder``/:data:`TOKEN_FILE`, readable by the owner only (0600)."""
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / TOKEN_FILE
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    try:
        os.fchmod(fd, 0o600)  # an existing file keeps its mode through O_CREAT
        os.write(fd, (token + "\n").encode())
    finally:
        os.close(fd)
    return path


def token_matches(offered: object, expected: str) -> bool:
    """Whether a hello's ``token`` value equals the run's token (constant-time comparison)."""
    if not isinstance(offered, str) or len(offered) > MAX_TOKEN_CHARS:
        return False
    return hmac.compare_digest(offered.encode(), expected.encode())


def bind_address(host: str, port: int) -> tuple[socket.AddressFamily, tuple]:
    """(socket family, address) for ``host``:``port``; IPv6 literals such as ``::1`` bind
    ``AF_INET6``. Raises :class:`UserInputError` for a host that does not resolve."""
    try:
        family = (socket.AF_INET6 if ipaddress.ip_address(host.strip("[]")).version == 6
                  else socket.AF_INET)
        host = host.strip("[]")
    except ValueError:  # a host name
        try:
            infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
        except OSError:
            raise UserInputError(f"--host {host!r} is not an IP address or known host") from None
        return infos[0][0], infos[0][4]
    return family, (host, port)


def is_loopback(host: str) -> bool:
    """Whether the address ``host`` binds to (see :func:`bind_address`) is a loopback one."""
    _family, address = bind_address(host, 0)
    return ipaddress.ip_address(address[0]).is_loopback
