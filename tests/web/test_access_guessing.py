"""Guessing the access code: limits per remote address and in total, not per
connection; exponential lock-outs; a real server with reconnecting clients."""

from __future__ import annotations

import re

import pytest

from app.devtools.wire_client import WireClient
from app.web.access import (
    CODE_ALPHABET,
    CODE_ATTEMPTS,
    CODE_LENGTH,
    GLOBAL_ATTEMPTS,
    GLOBAL_LOCKOUT_S,
    LOCKOUT_BASE_S,
    LOCKOUT_MAX_S,
    OperatorRoles,
    new_access_code,
)
from tests.support import connect_client, poll, running_app
from tests.web.test_access import NAMES, Clock, _has_label

BAIL_OUT_S = 60.0
CODE = "K7QX-M3PA"


def _code_ready(client: WireClient) -> bool:
    """The client's code field and its button have both arrived."""
    return _has_label(client, "Access code") and _has_label(client, "Enter code")


def _fail(roles: OperatorRoles, n: int, address: str, first_client: int) -> list[str]:
    return [roles.enter_code(first_client + k, "WRONG-123", address)[1] for k in range(n)]


def test_reconnecting_starts_nothing_afresh_and_lock_outs_double() -> None:
    clock = Clock()
    roles = OperatorRoles(["left"], access_code=CODE, clock=clock)
    # Five wrong codes, each from a new connection (client id) of one address.
    messages = _fail(roles, CODE_ATTEMPTS, "10.0.0.7", 100)
    assert "too many" in messages[-1]
    # A sixth connection, with the right code: refused while locked out.
    ok, message = roles.enter_code(200, CODE, "10.0.0.7")
    assert not ok and "try again in 60 s" in message
    # Another address is not affected.
    assert roles.enter_code(201, CODE, "10.0.0.8")[0]
    expected = LOCKOUT_BASE_S
    for _ in range(8):
        clock.t += expected + 0.5
        _fail(roles, CODE_ATTEMPTS, "10.0.0.7", 300)
        expected = min(2.0 * expected, LOCKOUT_MAX_S)
        clock.t += expected - 1.0
        assert not roles.enter_code(400, CODE, "10.0.0.7")[0], expected
    assert expected == LOCKOUT_MAX_S
    clock.t += 1.5
    assert roles.enter_code(401, " k7qxm3pa ", "10.0.0.7")[0]  # dash and case optional


def test_many_addresses_together_close_code_entry_for_everyone() -> None:
    clock = Clock()
    roles = OperatorRoles(["left"], access_code=CODE, clock=clock)
    assert roles.enter_code(1, CODE, "10.0.0.1")[0]
    for k in range(GLOBAL_ATTEMPTS):  # two wrong codes each from 15 addresses
        roles.enter_code(10 + k, "nope", f"10.0.1.{k // 2}")
    ok, message = roles.enter_code(99, CODE, "10.0.2.1")
    assert not ok and "closed for everyone" in message
    assert roles.authorized(1) and roles.may_move_tool(0, 1)  # who is in stays in
    assert any("closed for everyone" in n for n in roles.notices)
    clock.t += GLOBAL_LOCKOUT_S + 0.1
    assert roles.enter_code(99, CODE, "10.0.2.1")[0]


def test_a_generated_code_has_forty_bits() -> None:
    codes = {new_access_code() for _ in range(200)}
    assert len(codes) == 200
    for c in codes:
        assert re.fullmatch(rf"[{CODE_ALPHABET}]{{4}}-[{CODE_ALPHABET}]{{4}}", c), c
    assert len(CODE_ALPHABET) ** CODE_LENGTH >= 2**40


@pytest.mark.slow
def test_reconnecting_clients_of_a_real_server_share_one_limit() -> None:
    """Four connections, one after the other, enter wrong codes through the panel;
    after the fifth the address is locked and a fifth connection's right code is
    refused (the policy was per connection: 20 guesses over 4 connections went by)."""
    with running_app(access_code=CODE) as live:
        for k in range(4):
            c = connect_client(live, NAMES, BAIL_OUT_S,
                               ready=_code_ready)
            try:
                for _ in range(2):
                    n = live.roles.code_entries
                    c.set_gui("Access code", f"BAD{k}")
                    c.set_gui("Enter code", True)
                    assert poll(lambda n=n: live.roles.code_entries > n, BAIL_OUT_S)
            finally:
                c.close()
        assert live.roles.wrong_codes == CODE_ATTEMPTS  # the 6th-8th were not even tried
        c = connect_client(live, NAMES, BAIL_OUT_S, ready=_code_ready)
        try:
            n = live.roles.code_entries
            c.set_gui("Access code", CODE)
            c.set_gui("Enter code", True)
            assert poll(lambda: live.roles.code_entries > n, BAIL_OUT_S)
            assert not any(live.roles.authorized(k) for k in range(64))
            assert live.roles.wrong_codes == CODE_ATTEMPTS
        finally:
            c.close()
