"""Who calls a chip server and what its call's metadata asks: the caller's user (the name of its
token, the server's word) and process, the token check every call passes first, and the wait for the
lease a caller allows.  No RL imports."""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from typing import Any

import grpc

from sb3_photonic_snn.remote.tokens import TokenTable

LOG = logging.getLogger("sb3_photonic_snn.chip_server")


def metadata(ctx: grpc.ServicerContext) -> dict[str, str]:
    """The call's metadata as a dict."""
    return {k: v for k, v in ctx.invocation_metadata()}


def lease_wait_s(ctx: grpc.ServicerContext) -> float:
    """The caller's ``x-lease-wait-s``: a finite number of seconds >= 0 (0 when not given)."""
    raw = metadata(ctx).get("x-lease-wait-s", "0")
    try:
        wait = float(raw)
    except ValueError:
        wait = math.nan
    if not math.isfinite(wait) or wait < 0:
        ctx.abort(
            grpc.StatusCode.INVALID_ARGUMENT,
            f"x-lease-wait-s must be a finite number of seconds >= 0, got {raw[:40]!r}",
        )
    return wait


def caller(ctx: grpc.ServicerContext, tokens: TokenTable) -> tuple[str, str]:
    """``(user, client)``: the user is the name of the caller's token (the server's word, which no
    other token holder can claim), the client that user's own process name (``x-client-id``, else the
    caller's address).  The lease belongs to ``user/client``."""
    meta = metadata(ctx)
    user = tokens.identify(meta.get("authorization", "")) or "?"
    return user, f"{user}/{meta.get('x-client-id', ctx.peer())[:128]}"


class TokenCheck(grpc.ServerInterceptor):
    """Refuses (UNAUTHENTICATED, logged) every call whose bearer token is none of the server's users';
    each comparison takes the same time whatever the token (:meth:`TokenTable.identify`)."""

    def __init__(self, tokens: TokenTable) -> None:
        self.tokens = tokens

        def deny(_req: Any, ctx: grpc.ServicerContext) -> None:
            LOG.warning("refused a call from %s: missing, wrong or revoked token", ctx.peer())
            ctx.abort(grpc.StatusCode.UNAUTHENTICATED, "a valid token is needed (authorization: Bearer ...)")

        self.deny = grpc.unary_unary_rpc_method_handler(deny)

    def intercept_service(self, continuation: Callable, details: grpc.HandlerCallDetails) -> Any:
        given = dict(details.invocation_metadata).get("authorization", "")
        if self.tokens.identify(given) is not None:
            return continuation(details)
        return self.deny
