"""Where webhooks may not go: plain http, this machine, private networks, metadata addresses."""

from __future__ import annotations

import asyncio

import pytest

from service.settings import ServiceSettings
from service.webhook_targets import TargetRefused, check_scheme_and_literal, check_target

STRICT = ServiceSettings()
OPEN = ServiceSettings(webhook_allow_http=True, webhook_allow_private_addresses=True)


@pytest.mark.parametrize(
    "url",
    [
        "https://127.0.0.1/hook",
        "https://169.254.169.254/latest/meta-data",  # a cloud's metadata service
        "https://10.1.2.3/hook",
        "https://192.168.0.5/hook",
        "https://100.64.0.1/hook",  # carrier-grade NAT, not public either
        "https://[::1]/hook",
        "https://[::ffff:127.0.0.1]/hook",
        "https://[fe80::1]/hook",
        "https://0.0.0.0/hook",
    ],
)
def test_literal_non_public_addresses_are_refused(url: str) -> None:
    with pytest.raises(TargetRefused, match="not a public address"):
        check_scheme_and_literal(url, STRICT)
    check_scheme_and_literal(url, OPEN)


def test_plain_http_is_refused_unless_allowed() -> None:
    with pytest.raises(TargetRefused, match="https"):
        check_scheme_and_literal("http://hooks.example.com/x", STRICT)
    check_scheme_and_literal("http://hooks.example.com/x", ServiceSettings(webhook_allow_http=True))
    check_scheme_and_literal("https://93.184.216.34/x", STRICT)


def test_a_name_is_judged_by_what_it_resolves_to() -> None:
    # "localhost" passes any name check; it resolves to loopback.
    with pytest.raises(TargetRefused, match="resolves to"):
        asyncio.run(check_target("https://localhost:8443/hook", STRICT))
    asyncio.run(check_target("https://localhost:8443/hook", OPEN))


def test_a_name_that_does_not_resolve_is_a_temporary_failure() -> None:
    with pytest.raises(OSError):
        asyncio.run(check_target("https://no-such-host.invalid/hook", STRICT))
