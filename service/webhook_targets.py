"""Where a webhook may go: beyond the host allow-list, never to this machine, a private
network or a cloud's metadata address, and never in plain http, unless settings allow it.

An allowed name can still resolve anywhere (``*.example.com`` covers a name someone points
at 127.0.0.1 or 169.254.169.254), so the check is on the addresses the name resolves to when
a delivery is sent. Between this resolution and the connection the name could resolve again;
a deployment that needs that closed too sends webhooks through an egress proxy.
"""

from __future__ import annotations

import asyncio
import ipaddress
import socket
from urllib.parse import urlsplit

from service.settings import ServiceSettings


class TargetRefused(ValueError):
    """A URL that the settings do not let a webhook reach."""


def _public(ip: ipaddress.IPv4Address | ipaddress.IPv6Address) -> bool:
    if isinstance(ip, ipaddress.IPv6Address) and ip.ipv4_mapped is not None:
        ip = ip.ipv4_mapped
    return ip.is_global and not ip.is_multicast


def check_scheme_and_literal(url: str, settings: ServiceSettings) -> None:
    """What can be judged without DNS (at submission): the scheme, and a literal address."""
    parts = urlsplit(url)
    if parts.scheme != "https" and not settings.webhook_allow_http:
        raise TargetRefused("must be https (plain http needs SOAC_WEBHOOK_ALLOW_HTTP)")
    try:
        ip = ipaddress.ip_address((parts.hostname or "").strip("[]"))
    except ValueError:
        return
    if not _public(ip) and not settings.webhook_allow_private_addresses:
        raise TargetRefused(
            f"{ip} is not a public address (SOAC_WEBHOOK_ALLOW_PRIVATE_ADDRESSES allows it)"
        )


async def check_target(url: str, settings: ServiceSettings) -> None:
    """Refuse ``url`` unless its scheme and every address its host resolves to are allowed.

    Raises :class:`TargetRefused`, or ``OSError`` when the name does not resolve (a
    temporary failure: the delivery is retried).
    """
    check_scheme_and_literal(url, settings)
    if settings.webhook_allow_private_addresses:
        return
    parts = urlsplit(url)
    port = parts.port or (443 if parts.scheme == "https" else 80)
    infos = await asyncio.get_running_loop().getaddrinfo(
        parts.hostname, port, type=socket.SOCK_STREAM
    )
    for *_, sockaddr in infos:
        ip = ipaddress.ip_address(sockaddr[0])
        if not _public(ip):
            raise TargetRefused(
                f"{parts.hostname} resolves to {ip}, not a public address "
                "(SOAC_WEBHOOK_ALLOW_PRIVATE_ADDRESSES allows it)"
            )
